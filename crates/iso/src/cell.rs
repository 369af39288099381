//! One marching-cubes cell: the classification rule, the face and interior ambiguities, and the
//! tables every cell of every brick reads.
//!
//! **Conventions.** Corner `n` of a cell sits at `(n & 1, n >> 1 & 1, n >> 2 & 1)`. Edge `e` runs
//! along axis `e / 4` from corner [`EDGE_LO`]`[e]`. A corner is *inside* when its value is
//! `≥ iso`; bit `n` of a cell's *case* is corner `n`'s inside bit.
//!
//! **Surfaces from faces.** The tables are not the 1987 list typed in: they are derived. On each
//! face the inside corners are cut off from the outside ones by segments joining the edges whose
//! ends differ, oriented so that the inside lies on the left seen from outside the cell; on a face
//! with two inside corners on one diagonal (an *ambiguous* face) the segments depend on whether the
//! inside corners are *joined* through the face's centre. The segments of the six faces close into
//! loops around the cell, and each loop is one polygon of the surface. Two cells that share a face
//! decide it from the same four values, so their polygons meet along the same segments and the
//! surface has no cracks, whatever the rest of each cell decides.
//!
//! **Methods.** [`Method::Mc33`] decides each ambiguous face by the asymptotic decider (Nielson and
//! Hamann 1991): the inside corners are joined when the saddle of the face's bilinear interpolant
//! is inside, which is exact in f64 from the products of the diagonals. It also decides the
//! interior (Chernyaev 1995, the MC33 cases 4, 6, 7, 10, 12, 13): where the cell's trilinear
//! interpolant joins two loops through a *tunnel*, the two polygons are replaced by a tube. The
//! test is exact in the sense of the interpolant's topology: its body saddles are found in closed
//! form, and a saddle inside the cell on the far side of the isovalue joins the two surface
//! patches its gradient lines reach ([`interior_join`]). So the surface has the topology of the
//! trilinear interpolant's isosurface. [`Method::McClassic`] reproduces the 1987 table's choice:
//! ambiguous faces separate the inside corners when a cell has at most four of them and join them
//! otherwise (the complementary symmetry that leaves holes between some neighbours), and no
//! interior test.

// Corners, edges and faces are numbered: loops over their indices read as the geometry does.
#![allow(clippy::needless_range_loop)]

use std::sync::OnceLock;

/// How cells are polygonised.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Marching cubes with the asymptotic decider on faces and MC33's interior test: the topology
    /// of the trilinear interpolant, crack-free.
    #[default]
    Mc33,
    /// The 1987 marching-cubes choice (may leave holes where an ambiguous face is decided
    /// differently by its two cells); for comparison.
    McClassic,
    /// Marching tetrahedra: six tetrahedra per cell around the diagonal from corner 0 to corner 7,
    /// every face split along the diagonal from its lowest corner, so neighbours agree.
    Tetra,
}

impl Method {
    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::Mc33 => "mc33",
            Method::McClassic => "mc-classic",
            Method::Tetra => "tetra",
        }
    }

    /// Parses a command-line name.
    pub fn parse(s: &str) -> Option<Method> {
        match s {
            "mc33" | "mc" => Some(Method::Mc33),
            "mc-classic" | "classic" => Some(Method::McClassic),
            "tetra" | "mt" => Some(Method::Tetra),
            _ => None,
        }
    }
}

/// The lower corner of each edge.
pub const EDGE_LO: [u8; 12] = [0, 2, 4, 6, 0, 1, 4, 5, 0, 1, 2, 3];

/// The axis of edge `e`.
#[inline]
pub const fn edge_axis(e: usize) -> usize {
    e / 4
}

/// The upper corner of edge `e`.
#[inline]
pub const fn edge_hi(e: usize) -> u8 {
    EDGE_LO[e] | 1 << edge_axis(e)
}

/// The edge joining two corners that differ in one bit.
const fn edge_of(a: u8, b: u8) -> u8 {
    let lo = if a < b { a } else { b };
    let axis = (a ^ b).trailing_zeros() as usize;
    let mut e = axis * 4;
    while EDGE_LO[e] != lo {
        e += 1;
    }
    e as u8
}

/// The corner of face `f` (axis `f / 2`, side `f % 2`) at in-plane position `(u, v)`, where `u`
/// runs along axis `(a + 1) % 3` and `v` along `(a + 2) % 3`.
const fn face_corner(f: usize, u: u8, v: u8) -> u8 {
    let a = f / 2;
    (((f % 2) as u8) << a) | (u << ((a + 1) % 3)) | (v << ((a + 2) % 3))
}

/// Face `f`'s corners in `(u, v)` order `00, 10, 11, 01`: the order of the asymptotic decider,
/// which both cells sharing the face use.
pub const FACE_UV: [[u8; 4]; 6] = {
    let mut t = [[0u8; 4]; 6];
    let mut f = 0;
    while f < 6 {
        t[f] = [
            face_corner(f, 0, 0),
            face_corner(f, 1, 0),
            face_corner(f, 1, 1),
            face_corner(f, 0, 1),
        ];
        f += 1;
    }
    t
};

/// Face `f`'s corners counter-clockwise seen from outside the cell (`u × v` is the axis, so
/// `(u, v)` order is counter-clockwise from the positive side).
pub(crate) const FACE_CCW: [[u8; 4]; 6] = {
    let mut t = [[0u8; 4]; 6];
    let mut f = 0;
    while f < 6 {
        let q = FACE_UV[f];
        t[f] = if f % 2 == 1 {
            q
        } else {
            [q[0], q[3], q[2], q[1]]
        };
        f += 1;
    }
    t
};

/// Whether the inside corners of an ambiguous face are joined through its centre: the saddle of
/// the bilinear interpolant is inside. `a` are the face's values minus the isovalue in
/// [`FACE_UV`] order; the saddle value minus `iso` is `(a₀a₂ − a₁a₃) / (a₀ + a₂ − a₁ − a₃)`, whose
/// denominator has the sign of the inside diagonal, so the test is a comparison of the diagonals'
/// products: exact in f64 for f32 inputs (24-bit significands multiply exactly), and the same for
/// both cells that share the face.
#[inline]
pub fn face_joined(a: [f64; 4]) -> bool {
    let (d02, d13) = (a[0] * a[2], a[1] * a[3]);
    if a[0] >= 0.0 { d02 >= d13 } else { d13 >= d02 }
}

/// The loops of case `case` with the ambiguous faces in `joined` (bit `f`: face `f`'s inside
/// corners joined): each loop lists the edges of one polygon, counter-clockwise seen from outside
/// the inside region (so its right-hand normal points out of `value ≥ iso`).
fn trace_loops(case: u8, joined: u8) -> Vec<Vec<u8>> {
    let inside = |c: u8| case >> c & 1 == 1;
    let mut succ = [u8::MAX; 12];
    for f in 0..6 {
        let c = FACE_CCW[f];
        let edges: [u8; 4] = std::array::from_fn(|i| edge_of(c[i], c[(i + 1) % 4]));
        let ins = c.map(inside);
        // Walking counter-clockwise: an exit edge goes inside → outside, an entry edge back in.
        let exits: Vec<usize> = (0..4).filter(|&i| ins[i] && !ins[(i + 1) % 4]).collect();
        let entries: Vec<usize> = (0..4).filter(|&i| !ins[i] && ins[(i + 1) % 4]).collect();
        match exits.len() {
            0 => {}
            1 => succ[edges[exits[0]] as usize] = edges[entries[0]],
            _ => {
                // Joined: each outside corner is cut off (exit to the next entry); separated:
                // each inside corner is (exit to the entry before it).
                let j = joined >> f & 1 == 1;
                for &i in &exits {
                    let to = if j { (i + 1) % 4 } else { (i + 3) % 4 };
                    debug_assert!(entries.contains(&to));
                    succ[edges[i] as usize] = edges[to];
                }
            }
        }
    }
    let mut seen = [false; 12];
    let mut loops = Vec::new();
    for e in 0..12 {
        if succ[e] == u8::MAX || seen[e] {
            continue;
        }
        let mut l = Vec::new();
        let mut x = e;
        while !seen[x] {
            seen[x] = true;
            l.push(x as u8);
            x = succ[x] as usize;
            assert!(
                x != u8::MAX as usize,
                "a face segment ends at an edge no face continues"
            );
        }
        assert_eq!(x, e, "loops close");
        // The trace keeps the inside on the left on the cell's faces, which winds the polygon
        // clockwise seen from outside the inside region: reverse it.
        l.reverse();
        loops.push(l);
    }
    loops
}

/// One entry of the tables: a case with its ambiguous faces decided.
pub(crate) struct Entry {
    /// Triangles (edge triples, or loop centres from [`CENTRE_BASE`]) of every loop.
    pub tris: Box<[[u8; 3]]>,
    /// The loops themselves (for the interior test and tubes).
    pub loops: Box<[Box<[u8]>]>,
    /// The edges the surface crosses, when every triangle is on them (no loop centre): the
    /// fast path, which makes each edge's vertex once and indexes the triangles by edge.
    pub edges: Option<Box<[u8]>>,
}

/// The derived tables: per case, its ambiguous faces; per (case, decided faces), the polygons.
pub(crate) struct Tables {
    /// Bit `f` set: face `f` has two inside corners on one diagonal in this case.
    pub ambiguous: [u8; 256],
    /// Indexed by `case · 64 + joined`, `joined` restricted to the case's ambiguous faces.
    pub entries: Vec<Entry>,
}

/// The two faces cube edge `e` lies on, as a bit set.
fn edge_faces(e: u8) -> u8 {
    let (e, mut set) = (e as usize, 0u8);
    for b in 0..3 {
        if b != edge_axis(e) {
            set |= 1 << (b * 2 + (EDGE_LO[e] as usize >> b & 1));
        }
    }
    set
}

/// The first vertex index of the loop centres, after the edges and a tube's ring: vertex
/// `CENTRE_BASE + k` is the centroid of loop `k`'s points.
pub(crate) const CENTRE_BASE: u8 = 20;

/// The triangles of loop `k` (`l`): a fan from a vertex that shares no face with any vertex but
/// its neighbours, so that no triangle lies in a face of the cell (where the neighbour's surface
/// is); a loop that crosses one face twice may have no such vertex, and is fanned from its
/// centre instead.
fn triangulate(k: usize, l: &[u8]) -> Vec<[u8; 3]> {
    let n = l.len();
    let apex = (0..n).find(|&a| {
        (0..n).all(|j| {
            j == a
                || j == (a + 1) % n
                || (j + 1) % n == a
                || edge_faces(l[a]) & edge_faces(l[j]) == 0
        })
    });
    match apex {
        Some(a) => (1..n - 1)
            .map(|i| [l[a], l[(a + i) % n], l[(a + i + 1) % n]])
            .collect(),
        None => {
            let c = CENTRE_BASE + k as u8;
            (0..n).map(|i| [c, l[i], l[(i + 1) % n]]).collect()
        }
    }
}

impl Tables {
    fn build() -> Tables {
        let mut ambiguous = [0u8; 256];
        for (case, amb) in ambiguous.iter_mut().enumerate() {
            for f in 0..6 {
                let q = FACE_UV[f].map(|c| case >> c & 1 == 1);
                if q[0] == q[2] && q[1] == q[3] && q[0] != q[1] {
                    *amb |= 1 << f;
                }
            }
        }
        let mut entries = Vec::with_capacity(256 * 64);
        for case in 0..256usize {
            for joined in 0..64u8 {
                let joined = joined & ambiguous[case];
                let loops = trace_loops(case as u8, joined);
                let loop_tris: Vec<Box<[[u8; 3]]>> = loops
                    .iter()
                    .enumerate()
                    .map(|(k, l)| triangulate(k, l).into_boxed_slice())
                    .collect();
                let tris: Box<[[u8; 3]]> =
                    loop_tris.iter().flat_map(|t| t.iter().copied()).collect();
                let centres = tris.iter().flatten().any(|&e| e >= CENTRE_BASE);
                let mut edges: Vec<u8> = loops.iter().flatten().copied().collect();
                edges.sort_unstable();
                entries.push(Entry {
                    tris,
                    loops: loops.into_iter().map(Vec::into_boxed_slice).collect(),
                    edges: (!centres).then(|| edges.into_boxed_slice()),
                });
            }
        }
        Tables { ambiguous, entries }
    }

    /// The tables, built once.
    pub fn get() -> &'static Tables {
        static T: OnceLock<Tables> = OnceLock::new();
        T.get_or_init(Tables::build)
    }

    /// The decided faces of a cell: bit `f` set when ambiguous face `f` joins its inside corners.
    #[inline]
    pub fn joined(&self, case: u8, v: &[f32; 8], iso: f32, method: Method) -> u8 {
        let amb = self.ambiguous[case as usize];
        if amb == 0 {
            return 0;
        }
        if method == Method::McClassic {
            return if case.count_ones() > 4 { amb } else { 0 };
        }
        let mut joined = 0;
        for f in 0..6 {
            if amb >> f & 1 == 1 {
                let a = FACE_UV[f].map(|c| f64::from(v[c as usize]) - f64::from(iso));
                if face_joined(a) {
                    joined |= 1 << f;
                }
            }
        }
        joined
    }

    #[inline]
    pub fn entry(&self, case: u8, joined: u8) -> &Entry {
        &self.entries[case as usize * 64 + joined as usize]
    }
}

/// The crossing of edge `e` as the fraction from its lower corner: `(iso − a) / (b − a)` in f64,
/// kept [`EDGE_MARGIN`] away from both corners so that a value equal to the isovalue never puts
/// two vertices of a triangle at one point.
#[inline]
pub fn crossing(a: f32, b: f32, iso: f32) -> f64 {
    let (a, b) = (f64::from(a), f64::from(b));
    ((f64::from(iso) - a) / (b - a)).clamp(EDGE_MARGIN, 1.0 - EDGE_MARGIN)
}

/// How close to a corner (in cell edges) a vertex may come: 1/256, far above f32 rounding at
/// Visible-Human coordinates (2048 voxels: 2.4·10⁻⁴) and far below the 0.5-voxel accuracy bound.
pub const EDGE_MARGIN: f64 = 1.0 / 256.0;

/// The cell-local position of edge `e`'s crossing.
pub(crate) fn edge_point(e: usize, v: &[f32; 8], iso: f32) -> [f64; 3] {
    let lo = EDGE_LO[e];
    let t = crossing(v[lo as usize], v[edge_hi(e) as usize], iso);
    let mut p = [0.0; 3];
    for (a, x) in p.iter_mut().enumerate() {
        *x = f64::from(lo >> a & 1);
    }
    p[edge_axis(e)] += t;
    p
}

/// The cell's trilinear interpolant minus the isovalue, as polynomial coefficients
/// `c0 + cx·x + cy·y + cz·z + cxy·xy + cyz·yz + cxz·xz + cxyz·xyz`.
#[derive(Clone, Copy, Debug)]
struct Trilinear {
    c0: f64,
    cx: f64,
    cy: f64,
    cz: f64,
    cxy: f64,
    cyz: f64,
    cxz: f64,
    cxyz: f64,
}

impl Trilinear {
    fn new(a: &[f64; 8]) -> Trilinear {
        Trilinear {
            c0: a[0],
            cx: a[1] - a[0],
            cy: a[2] - a[0],
            cz: a[4] - a[0],
            cxy: a[3] - a[2] - a[1] + a[0],
            cyz: a[6] - a[4] - a[2] + a[0],
            cxz: a[5] - a[4] - a[1] + a[0],
            cxyz: a[7] - a[6] - a[5] - a[3] + a[4] + a[2] + a[1] - a[0],
        }
    }

    fn value(&self, [x, y, z]: [f64; 3]) -> f64 {
        self.c0
            + self.cx * x
            + self.cy * y
            + self.cz * z
            + self.cxy * x * y
            + self.cyz * y * z
            + self.cxz * x * z
            + self.cxyz * x * y * z
    }

    fn gradient(&self, [x, y, z]: [f64; 3]) -> [f64; 3] {
        [
            self.cx + self.cxy * y + self.cxz * z + self.cxyz * y * z,
            self.cy + self.cxy * x + self.cyz * z + self.cxyz * x * z,
            self.cz + self.cxz * x + self.cyz * y + self.cxyz * x * y,
        ]
    }

    /// Off-diagonal Hessian entries `(f_xy, f_xz, f_yz)` (the diagonal is zero).
    fn hessian(&self, [x, y, z]: [f64; 3]) -> [f64; 3] {
        [
            self.cxy + self.cxyz * z,
            self.cxz + self.cxyz * y,
            self.cyz + self.cxyz * x,
        ]
    }

    /// The critical points (zero gradient): at most two, in closed form. Shifting to
    /// `(p, q, r) = −(cyz, cxz, cxy) / cxyz` removes the quadratic terms, leaving
    /// `C0 + C1·X + C2·Y + C3·Z + k·XYZ`, whose critical points have `(XYZ)² = −C1C2C3 / k³`.
    /// Without the cubic term the gradient is linear. No allocation: it runs for every cell
    /// with two loops or more.
    fn critical_points(&self) -> impl Iterator<Item = [f64; 3]> {
        self.critical_pair().into_iter().flatten()
    }

    fn critical_pair(&self) -> [Option<[f64; 3]>; 2] {
        let scale = [
            self.cx, self.cy, self.cz, self.cxy, self.cyz, self.cxz, self.cxyz,
        ]
        .iter()
        .fold(self.c0.abs(), |m, v| m.max(v.abs()));
        if scale == 0.0 {
            return [None, None];
        }
        let k = self.cxyz;
        if k.abs() <= 1e-12 * scale {
            // cx + cxy·y + cxz·z = 0, cy + cxy·x + cyz·z = 0, cz + cxz·x + cyz·y = 0.
            let m = [
                [0.0, self.cxy, self.cxz],
                [self.cxy, 0.0, self.cyz],
                [self.cxz, self.cyz, 0.0],
            ];
            let b = [-self.cx, -self.cy, -self.cz];
            return [solve3(m, b), None];
        }
        let (p, q, r) = (-self.cyz / k, -self.cxz / k, -self.cxy / k);
        let g = self.gradient([p, q, r]);
        let (c1, c2, c3) = (g[0], g[1], g[2]);
        if c1 == 0.0 || c2 == 0.0 || c3 == 0.0 {
            return [None, None];
        }
        let d = -c1 * c2 * c3 / (k * k * k);
        if d.is_nan() || d < 0.0 {
            return [None, None];
        }
        let s = d.sqrt();
        [s, -s].map(|xyz| Some([p - xyz * k / c1, q - xyz * k / c2, r - xyz * k / c3]))
    }
}

fn solve3(m: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    if d.abs() < 1e-300 {
        return None;
    }
    Some(std::array::from_fn(|i| {
        let mut mi = m;
        for (r, row) in mi.iter_mut().enumerate() {
            row[i] = b[r];
        }
        det(&mi) / d
    }))
}

/// The eigenvector of the symmetric zero-diagonal matrix `[[0, h0, h1], [h0, 0, h2], [h1, h2, 0]]`
/// for its largest (`largest`) or smallest eigenvalue, from the trigonometric roots of
/// `λ³ − (h0² + h1² + h2²)λ − 2h0h1h2`.
fn eigenvector(h: [f64; 3], largest: bool) -> Option<[f64; 3]> {
    let p = -(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
    if p >= 0.0 {
        return None;
    }
    let q = -2.0 * h[0] * h[1] * h[2];
    let m = 2.0 * (-p / 3.0).sqrt();
    let arg = ((3.0 * q / (2.0 * p)) * (-3.0 / p).sqrt()).clamp(-1.0, 1.0);
    let theta = arg.acos() / 3.0;
    let k = if largest { 0.0 } else { 2.0 };
    let lambda = m * (theta - 2.0 * std::f64::consts::PI * k / 3.0).cos();
    let rows = [
        [-lambda, h[0], h[1]],
        [h[0], -lambda, h[2]],
        [h[1], h[2], -lambda],
    ];
    // The null vector is the largest cross product of two rows.
    let mut best = [0.0; 3];
    let mut best_n = 0.0;
    for (i, j) in [(0, 1), (0, 2), (1, 2)] {
        let c = crate::mesh::cross(rows[i], rows[j]);
        let n = crate::mesh::norm(c);
        if n > best_n {
            best_n = n;
            best = c;
        }
    }
    (best_n > 0.0).then(|| best.map(|v| v / best_n))
}

/// Union-find over the 8 corners.
fn root(parent: &mut [u8; 8], mut c: u8) -> u8 {
    while parent[c as usize] != c {
        parent[c as usize] = parent[parent[c as usize] as usize];
        c = parent[c as usize];
    }
    c
}

/// A tunnel through a cell: the two loops it joins, and the body saddle it passes with the
/// direction of its axis there.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Tunnel {
    pub loops: (usize, usize),
    pub saddle: [f64; 3],
    pub axis: [f64; 3],
}

/// Which two loops of a cell the trilinear interpolant joins by a tunnel, if any.
///
/// The interpolant is harmonic, so each component of `{f ≥ iso}` in the cell meets the cell's
/// boundary, and two inside *patches* of the boundary (components of its inside part, which the
/// face decisions give) are joined inside the cell only through a body saddle of `f`: one with a
/// single positive Hessian eigenvalue (det H > 0) and a value above the isovalue, whose ascending
/// gradient lines along that eigenvector reach the two patches. Likewise two outside patches are
/// joined through a saddle with a single negative eigenvalue below the isovalue. Each of the two
/// patches is bounded by one loop; the tunnel replaces those two polygons by a tube.
///
/// `a` are the corner values minus the isovalue; `joined` the face decisions. Returns the loop
/// indices.
pub(crate) fn interior_join(a: &[f64; 8], joined: u8, loops: &[Box<[u8]>]) -> Option<Tunnel> {
    if loops.len() < 2 {
        return None;
    }
    let f = Trilinear::new(a);
    for s in f.critical_points() {
        if !s.iter().all(|&x| x > 0.0 && x < 1.0) {
            continue;
        }
        let value = f.value(s);
        let h = f.hessian(s);
        let det = h[0] * h[1] * h[2];
        let inside = if det > 0.0 && value > 0.0 {
            true
        } else if det < 0.0 && value < 0.0 {
            false
        } else {
            continue;
        };
        let Some(dir) = eigenvector(h, inside) else {
            continue;
        };
        // Patches of both kinds: union-find over the corners (joined along edges whose ends are
        // of one kind, and across an ambiguous face along the diagonal the face joins).
        let patches = |of_inside: bool| -> [u8; 8] {
            let kind = |c: u8| (a[c as usize] >= 0.0) == of_inside;
            let mut parent: [u8; 8] = std::array::from_fn(|c| c as u8);
            for e in 0..12 {
                let (lo, hi) = (EDGE_LO[e], edge_hi(e));
                if kind(lo) && kind(hi) {
                    let (x, y) = (root(&mut parent, lo), root(&mut parent, hi));
                    parent[x as usize] = y;
                }
            }
            for (fc, q) in FACE_UV.iter().enumerate() {
                for (c0, c1, o0, o1) in [(q[0], q[2], q[1], q[3]), (q[1], q[3], q[0], q[2])] {
                    // Joined for inside corners when the face joins them; for outside corners
                    // when it separates the inside ones.
                    if kind(c0)
                        && kind(c1)
                        && !kind(o0)
                        && !kind(o1)
                        && (joined >> fc & 1 == 1) == of_inside
                    {
                        let (x, y) = (root(&mut parent, c0), root(&mut parent, c1));
                        parent[x as usize] = y;
                    }
                }
            }
            std::array::from_fn(|c| root(&mut parent, c as u8))
        };
        let (pin, pout) = (patches(true), patches(false));
        let kind = |c: u8| (a[c as usize] >= 0.0) == inside;
        let mut reached = [None; 2];
        for (n, sign) in [1.0, -1.0].into_iter().enumerate() {
            let Some((face, uv)) = follow(&f, s, dir.map(|d| d * sign), inside) else {
                break;
            };
            let own = if inside { &pin } else { &pout };
            reached[n] = patch_at(&f, face, uv, inside, joined, &kind).map(|c| own[c as usize]);
        }
        let [Some(p), Some(q)] = reached else {
            continue;
        };
        if p == q {
            continue;
        }
        // Each loop borders one inside and one outside patch (those of its first edge's ends).
        let sides: Vec<(u8, u8)> = loops
            .iter()
            .map(|l| {
                let e = l[0] as usize;
                let (lo, hi) = (EDGE_LO[e], edge_hi(e));
                let (i, o) = if a[lo as usize] >= 0.0 {
                    (lo, hi)
                } else {
                    (hi, lo)
                };
                (pin[i as usize], pout[o as usize])
            })
            .collect();
        // The tube joins a loop of each patch that border one patch of the other kind: the one
        // the tube's wall faces.
        let key = |x: (u8, u8)| if inside { x } else { (x.1, x.0) };
        let (mut pair, mut several) = (None, false);
        for i in 0..loops.len() {
            for j in 0..loops.len() {
                let (ki, kj) = (key(sides[i]), key(sides[j]));
                if ki.0 == p && kj.0 == q && ki.1 == kj.1 {
                    several |= pair.is_some();
                    pair = Some((i, j));
                }
            }
        }
        if let (false, Some((i, j))) = (several, pair) {
            return Some(Tunnel {
                loops: (i, j),
                saddle: s,
                axis: dir,
            });
        }
    }
    None
}

/// Follows the gradient (ascending for `up`) from `s + 10⁻³·dir` until it leaves the cell; the
/// face it leaves by and the in-plane `(u, v)` there.
fn follow(f: &Trilinear, s: [f64; 3], dir: [f64; 3], up: bool) -> Option<(usize, [f64; 2])> {
    let mut p: [f64; 3] = std::array::from_fn(|i| s[i] + 1e-3 * dir[i]);
    let sign = if up { 1.0 } else { -1.0 };
    for _ in 0..4000 {
        let g = f.gradient(p);
        let n = crate::mesh::norm(g);
        if n == 0.0 || n.is_nan() {
            return None;
        }
        let next: [f64; 3] = std::array::from_fn(|i| p[i] + sign * 2e-3 * g[i] / n);
        if let Some(a) = (0..3).find(|&a| next[a] <= 0.0 || next[a] >= 1.0) {
            let side = usize::from(next[a] >= 1.0);
            let face = a * 2 + side;
            let clamp = |x: f64| x.clamp(0.0, 1.0);
            return Some((face, [clamp(next[(a + 1) % 3]), clamp(next[(a + 2) % 3])]));
        }
        p = next;
    }
    None
}

/// The corner (of the kind `inside` selects) whose patch holds point `uv` of face `face`.
fn patch_at(
    f: &Trilinear,
    face: usize,
    [u, v]: [f64; 2],
    inside: bool,
    joined: u8,
    kind: &dyn Fn(u8) -> bool,
) -> Option<u8> {
    let q = FACE_UV[face];
    let ks = q.map(kind);
    let separated_here =
        ks[0] == ks[2] && ks[1] == ks[3] && ks[0] != ks[1] && (joined >> face & 1 == 1) != inside;
    if !separated_here {
        return (0..4).find(|&i| ks[i]).map(|i| q[i]);
    }
    // Two regions of this kind, in opposite quadrants of the face's saddle.
    let corner = |c: u8| -> [f64; 3] { std::array::from_fn(|a| f64::from(c >> a & 1)) };
    let b = q.map(|c| f.value(corner(c)));
    let us = (b[0] - b[3]) / (b[0] - b[3] - b[1] + b[2]);
    let vs = (b[0] - b[1]) / (b[0] - b[1] - b[3] + b[2]);
    let uv = [(0u8, 0u8), (1, 0), (1, 1), (0, 1)];
    (0..4)
        .find(|&i| ks[i] && (u < us) == (uv[i].0 == 0) && (v < vs) == (uv[i].1 == 0))
        .map(|i| q[i])
}

/// Points of the ring a tube passes through at its saddle: the first vertex index after the 12
/// edges.
pub(crate) const RING_BASE: u8 = 12;
/// Vertices of the ring.
pub(crate) const RING: usize = 6;

/// The triangles of a cell whose tunnel joins two of its loops, as vertex triples (edges 0–11,
/// ring vertices from [`RING_BASE`]): every other loop as a fan, and a tube from the first loop
/// through a ring of points on the isosurface around the body saddle (in the plane across the
/// tunnel's axis) to the second. The ring keeps every wall triangle off the cell's faces, so the
/// faces stay exactly as the decider cut them. `ring` receives the ring's cell-local points.
pub(crate) fn tube(
    loops: &[Box<[u8]>],
    tunnel: &Tunnel,
    v: &[f32; 8],
    iso: f32,
    out: &mut Vec<[u8; 3]>,
    ring: &mut Vec<[f64; 3]>,
) {
    let (i, j) = tunnel.loops;
    for (k, l) in loops.iter().enumerate() {
        if k != i && k != j {
            out.extend(triangulate(k, l));
        }
    }
    let a: [f64; 8] = v.map(|x| f64::from(x) - f64::from(iso));
    let f = Trilinear::new(&a);
    let (s, axis) = (tunnel.saddle, tunnel.axis);
    // Two directions across the axis.
    let pick = if axis[0].abs() < 0.6 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let u = {
        let c = crate::mesh::cross(axis, pick);
        let n = crate::mesh::norm(c);
        c.map(|x| x / n)
    };
    let w = crate::mesh::cross(axis, u);
    let p = &loops[i];
    let pp: Vec<[f64; 3]> = p.iter().map(|&e| edge_point(e as usize, v, iso)).collect();
    // The ring winds against the first loop about the axis, as the far end of a tube does.
    let winding: f64 = (0..pp.len())
        .map(|k| {
            let (x, y) = (
                crate::mesh::sub(pp[k], s),
                crate::mesh::sub(pp[(k + 1) % pp.len()], s),
            );
            crate::mesh::dot(crate::mesh::cross(x, y), axis)
        })
        .sum();
    let turn = if winding > 0.0 { -1.0 } else { 1.0 };
    ring.clear();
    for k in 0..RING {
        let th = turn * std::f64::consts::TAU * k as f64 / RING as f64;
        let d: [f64; 3] = std::array::from_fn(|x| th.cos() * u[x] + th.sin() * w[x]);
        // Out to the cell's boundary along d, then the first crossing of the isovalue by
        // bisection (the saddle's side changes across the tunnel's wall); the boundary's
        // neighbourhood if none.
        let tmax = (0..3)
            .filter(|&x| d[x].abs() > 1e-12)
            .map(|x| {
                if d[x] > 0.0 {
                    (1.0 - s[x]) / d[x]
                } else {
                    -s[x] / d[x]
                }
            })
            .fold(f64::INFINITY, f64::min)
            * 0.98;
        let at = |t: f64| -> [f64; 3] { std::array::from_fn(|x| s[x] + t * d[x]) };
        let f0 = f.value(s);
        let mut t = 0.5 * tmax;
        let steps = 16;
        if let Some(k) = (1..=steps)
            .find(|&k| (f.value(at(tmax * k as f64 / steps as f64)) >= 0.0) != (f0 >= 0.0))
        {
            let (mut lo, mut hi) = (
                tmax * (k - 1) as f64 / steps as f64,
                tmax * k as f64 / steps as f64,
            );
            for _ in 0..30 {
                let mid = 0.5 * (lo + hi);
                if (f.value(at(mid)) >= 0.0) == (f0 >= 0.0) {
                    lo = mid
                } else {
                    hi = mid
                }
            }
            t = 0.5 * (lo + hi);
        }
        ring.push(at(t));
    }
    let rv: Vec<u8> = (0..RING as u8).map(|k| RING_BASE + k).collect();
    let rrev: Vec<u8> = rv.iter().rev().copied().collect();
    let rp: Vec<[f64; 3]> = ring.clone();
    let rprev: Vec<[f64; 3]> = rp.iter().rev().copied().collect();
    let q = &loops[j];
    let qp: Vec<[f64; 3]> = q.iter().map(|&e| edge_point(e as usize, v, iso)).collect();
    band(p, &pp, &rv, &rp, out);
    band(&rrev, &rprev, q, &qp, out);
}

/// Triangles between two closed polygons `p` and `q` with positions: every edge of both is used
/// in its own direction (`p[k] → p[k + 1]`), so `p` is walked forward and `q` backward, each step
/// taking the shorter new rung.
fn band(p: &[u8], pp: &[[f64; 3]], q: &[u8], qp: &[[f64; 3]], out: &mut Vec<[u8; 3]>) {
    let d = |a: [f64; 3], b: [f64; 3]| crate::mesh::norm(crate::mesh::sub(a, b));
    let (n, m) = (p.len(), q.len());
    let start = (0..m)
        .min_by(|&x, &y| d(pp[0], qp[x]).total_cmp(&d(pp[0], qp[y])))
        .unwrap_or(0);
    let (mut a, mut b) = (0, 0);
    let (mut first_a, mut first_b) = (None, None);
    while a < n || b < m {
        let (pi, qj) = (a % n, (start + m * 2 - b) % m);
        let (pn, qn) = ((a + 1) % n, (start + m * 2 - b - 1) % m);
        // No rung may come back before both polygons are walked, or the band is pinched shut:
        // walking all of one without a step on the other returns to a rung already made.
        let can_p = a < n && !(a + 1 == n && Some(b) == first_b);
        let can_q = b < m && !(b + 1 == m && Some(a) == first_a);
        let advance_p = can_p && (!can_q || d(pp[pn], qp[qj]) <= d(pp[pi], qp[qn]));
        if advance_p {
            out.push([p[pi], p[pn], q[qj]]);
            first_b.get_or_insert(b);
            a += 1;
        } else {
            out.push([q[qn], q[qj], p[pi]]);
            first_a.get_or_insert(a);
            b += 1;
        }
    }
}

/// The gradient of the cell's trilinear interpolant at cell-local `p` (per voxel).
pub(crate) fn cell_gradient(v: &[f32; 8], p: [f64; 3]) -> [f64; 3] {
    Trilinear::new(&v.map(f64::from)).gradient(p)
}

/// The six tetrahedra of a cell: corner paths `0 → 0 + e_a → 0 + e_a + e_b → 7` for the six
/// orders of the axes, each listed with positive orientation.
pub const TETS: [[u8; 4]; 6] = {
    let perms = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    let mut t = [[0u8; 4]; 6];
    let mut i = 0;
    while i < 6 {
        let [a, b, _] = perms[i];
        let c1 = 1u8 << a;
        let c2 = c1 | 1u8 << b;
        // Even permutations are positively oriented with this path; odd ones swap two corners.
        t[i] = if i == 0 || i == 3 || i == 4 {
            [0, c1, c2, 7]
        } else {
            [0, c2, c1, 7]
        };
        i += 1;
    }
    t
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_are_closed_and_every_crossing_edge_is_used_once() {
        let t = Tables::get();
        for case in 0..256usize {
            let crossing: Vec<usize> = (0..12)
                .filter(|&e| (case >> EDGE_LO[e] & 1) != (case >> edge_hi(e) & 1))
                .collect();
            for joined in 0..64u8 {
                let e = t.entry(case as u8, joined & t.ambiguous[case]);
                let mut used: Vec<usize> = e
                    .loops
                    .iter()
                    .flat_map(|l| l.iter().map(|&x| x as usize))
                    .collect();
                used.sort();
                assert_eq!(used, crossing, "case {case} joined {joined}");
                assert!(e.loops.iter().all(|l| l.len() >= 3));
            }
        }
        assert_eq!(
            t.ambiguous[0b1000_0001], 0,
            "opposite corners share no face"
        );
        assert_eq!(t.ambiguous[0b0000_1001].count_ones(), 1);
    }

    #[test]
    fn polygons_face_out_of_the_inside() {
        // Corner 0 inside alone: the triangle's normal points away from it, along (1, 1, 1).
        let t = Tables::get();
        let e = t.entry(1, 0);
        assert_eq!(e.tris.len(), 1);
        let v = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let [a, b, c] = e.tris[0].map(|x| edge_point(x as usize, &v, 0.5));
        let n = crate::mesh::cross(crate::mesh::sub(b, a), crate::mesh::sub(c, a));
        assert!(n.iter().all(|&x| x > 0.0), "{n:?}");
    }

    #[test]
    fn tetrahedra_are_positive_and_fill_the_cube() {
        let corner = |c: u8| -> [f64; 3] { std::array::from_fn(|a| f64::from(c >> a & 1)) };
        let mut total = 0.0;
        for t in TETS {
            let [a, b, c, d] = t.map(corner);
            let vol = crate::mesh::dot(
                crate::mesh::sub(b, a),
                crate::mesh::cross(crate::mesh::sub(c, a), crate::mesh::sub(d, a)),
            ) / 6.0;
            assert!(vol > 0.0, "{t:?}");
            total += vol;
        }
        assert!((total - 1.0).abs() < 1e-12);
    }

    #[test]
    fn critical_points_have_zero_gradient() {
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        let mut found = 0;
        for _ in 0..2000 {
            let a: [f64; 8] = std::array::from_fn(|_| rnd());
            let f = Trilinear::new(&a);
            for s in f.critical_points() {
                let g = f.gradient(s);
                let scale = 1.0 + s.iter().map(|x| x.abs()).fold(0.0, f64::max).powi(2);
                assert!(crate::mesh::norm(g) < 1e-8 * scale, "{a:?} {s:?} {g:?}");
                found += 1;
            }
        }
        assert!(found > 500);
    }

    #[test]
    fn a_diagonal_pair_is_joined_by_a_tunnel_when_the_body_saddle_is_inside() {
        // Case 4: corners 0 and 7 inside. Strongly inside corners with weakly outside others
        // make a tube through the centre; weakly inside corners two separate caps.
        let t = Tables::get();
        let case = 0b1000_0001u8;
        let e = t.entry(case, 0);
        assert_eq!(e.loops.len(), 2);
        let tunnel = [1.0, -0.1, -0.1, -0.1, -0.1, -0.1, -0.1, 1.0];
        let t = interior_join(&tunnel, 0, &e.loops).expect("a tunnel");
        assert!(t.saddle.iter().all(|&x| (x - 0.5).abs() < 1e-9), "{t:?}");
        let caps = [0.1, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, 0.1];
        assert!(interior_join(&caps, 0, &e.loops).is_none());
    }
}
