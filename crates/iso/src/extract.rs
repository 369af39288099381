//! Isosurface extraction over blocks of voxels: one brick's payload, or a whole unbricked
//! volume. A block's cells are visited in z layers, rows and runs; runs in macro-cells whose
//! range cannot cross the isovalue are never classified (Flying Edges' trimming at the scale of
//! 8³ cells, from the ranges the brick keeps). Each vertex lies on a lattice edge of its level and
//! is made once per block through two plane tables and one slab table (the edges of the current
//! layer); vertices on the block's border carry a global edge key, which the merge
//! ([`merge`]) uses to share them between blocks.

use brickvol_volume::{Grid, Scalar, ScalarType};

use crate::cell::{self, EDGE_LO, Method, TETS, Tables, edge_axis};
use crate::mesh::Mesh;

/// Lattice edge kinds: 0–2 the axes, 3–5 the face diagonals of the faces normal to x, y, z (from
/// the face's lowest corner), 6 the body diagonal.
const KIND_STEP: [[i64; 3]; 7] = [
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [0, 1, 1],
    [1, 0, 1],
    [1, 1, 0],
    [1, 1, 1],
];
/// Where each kind's slot lives: in the plane of its lower point (x, y, the z-normal diagonal) or
/// in the slab above it; and its index there.
const KIND_SLOT: [(bool, usize); 7] = [
    (true, 0),
    (true, 1),
    (false, 0),
    (false, 1),
    (false, 2),
    (true, 2),
    (false, 3),
];
const PLANE_KINDS: usize = 3;
const SLAB_KINDS: usize = 4;

/// The kind of the lattice edge from corner `u` to corner `w ⊇ u` of a cell.
const fn kind_of(u: u8, w: u8) -> u8 {
    match w ^ u {
        1 => 0,
        2 => 1,
        4 => 2,
        6 => 3,
        5 => 4,
        3 => 5,
        _ => 6,
    }
}

/// A vertex reference inside a cell: the lattice point offset of the edge's lower end (bits of a
/// corner) and the edge's kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct EdgeRef {
    lo: u8,
    kind: u8,
}

/// Marching tetrahedra tables: per tetrahedron of [`TETS`] and per case of its four corners, the
/// triangles as (lower corner, upper corner) pairs, oriented out of the inside by the geometry of
/// edge midpoints (generic positions, so the orientation is exact combinatorially).
struct TetTables {
    tris: Vec<Vec<[EdgeRef; 3]>>, // index tet * 16 + case
}

impl TetTables {
    fn get() -> &'static TetTables {
        static T: std::sync::OnceLock<TetTables> = std::sync::OnceLock::new();
        T.get_or_init(|| {
            let corner = |c: u8| -> [f64; 3] { std::array::from_fn(|a| f64::from(c >> a & 1)) };
            let mut tris = Vec::with_capacity(96);
            for tet in TETS {
                for case in 0..16u8 {
                    let ins: Vec<u8> = (0..4)
                        .filter(|&i| case >> i & 1 == 1)
                        .map(|i| tet[i])
                        .collect();
                    let outs: Vec<u8> = (0..4)
                        .filter(|&i| case >> i & 1 == 0)
                        .map(|i| tet[i])
                        .collect();
                    let edge = |a: u8, b: u8| {
                        let (u, w) = if a & b == a { (a, b) } else { (b, a) };
                        EdgeRef {
                            lo: u,
                            kind: kind_of(u, w),
                        }
                    };
                    let mid = |a: u8, b: u8| -> [f64; 3] {
                        let (p, q) = (corner(a), corner(b));
                        std::array::from_fn(|i| (p[i] + q[i]) * 0.5)
                    };
                    let mut list = Vec::new();
                    let mut polys: Vec<Vec<(u8, u8)>> = Vec::new();
                    match (ins.len(), outs.len()) {
                        (1, 3) => polys.push(outs.iter().map(|&o| (ins[0], o)).collect()),
                        (3, 1) => polys.push(ins.iter().map(|&i| (i, outs[0])).collect()),
                        (2, 2) => polys.push(vec![
                            (ins[0], outs[0]),
                            (ins[0], outs[1]),
                            (ins[1], outs[1]),
                            (ins[1], outs[0]),
                        ]),
                        _ => {}
                    }
                    let centroid = |cs: &[u8]| -> [f64; 3] {
                        let n = cs.len() as f64;
                        std::array::from_fn(|i| cs.iter().map(|&c| corner(c)[i]).sum::<f64>() / n)
                    };
                    for poly in polys {
                        let out_dir = crate::mesh::sub(centroid(&outs), centroid(&ins));
                        for k in 1..poly.len() - 1 {
                            let mut t = [poly[0], poly[k], poly[k + 1]];
                            let [a, b, c] = t.map(|(x, y)| mid(x, y));
                            let n =
                                crate::mesh::cross(crate::mesh::sub(b, a), crate::mesh::sub(c, a));
                            if crate::mesh::dot(n, out_dir) < 0.0 {
                                t.swap(1, 2);
                            }
                            list.push(t.map(|(x, y)| edge(x, y)));
                        }
                    }
                    tris.push(list);
                }
            }
            TetTables { tris }
        })
    }
}

/// What extraction counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct CellCounts {
    /// Cells whose case was computed.
    pub cells_classified: u64,
    /// Cells that produced triangles.
    pub cells_active: u64,
    /// Cells skipped without classification, in macro-cells that cannot cross.
    pub cells_trimmed: u64,
    /// Cells left out for a NaN or infinite corner.
    pub cells_non_finite: u64,
    /// Cells whose interior test joined two loops by a tube.
    pub tunnels: u64,
}

impl CellCounts {
    pub(crate) fn add(&mut self, o: &CellCounts) {
        self.cells_classified += o.cells_classified;
        self.cells_active += o.cells_active;
        self.cells_trimmed += o.cells_trimmed;
        self.cells_non_finite += o.cells_non_finite;
        self.tunnels += o.tunnels;
    }
}

/// The triangles of one or more blocks, before vertices are shared between blocks: what one
/// thread made, block after block, in buffers it keeps growing (no allocation per block).
#[derive(Debug, Default)]
pub struct BlockMesh {
    /// The vertices and triangles (indices local to each block).
    pub mesh: Mesh,
    /// Vertices on a block's border: (index local to its block, global edge key).
    pub shared: Vec<(u32, u64)>,
    /// What was counted.
    pub counts: CellCounts,
    /// Where each block's part is.
    pub blocks: Vec<BlockRange>,
}

impl BlockMesh {
    /// Empties the buffers, keeping their memory.
    pub fn clear(&mut self) {
        self.mesh.positions.clear();
        self.mesh.normals.clear();
        self.mesh.triangles.clear();
        self.shared.clear();
        self.blocks.clear();
        self.counts = CellCounts::default();
    }
}

/// Where one block's vertices, triangles and shared vertices are in a [`BlockMesh`].
#[derive(Clone, Debug, Default)]
pub struct BlockRange {
    /// The block's place in the fixed order of the merge.
    pub index: usize,
    /// Its vertices.
    pub vertices: std::ops::Range<usize>,
    /// Its triangles.
    pub triangles: std::ops::Range<usize>,
    /// Its shared vertices.
    pub shared: std::ops::Range<usize>,
}

/// A vertex table of one plane or slab: ids by slot, and the slots set (to reset only those).
#[derive(Default)]
struct Slots {
    ids: Vec<u32>,
    touched: Vec<u32>,
}

impl Slots {
    fn reset(&mut self, len: usize) {
        if self.ids.len() != len {
            self.ids.clear();
            self.ids.resize(len, u32::MAX);
        } else {
            for &i in &self.touched {
                self.ids[i as usize] = u32::MAX;
            }
        }
        self.touched.clear();
    }

    fn clear(&mut self) {
        for &i in &self.touched {
            self.ids[i as usize] = u32::MAX;
        }
        self.touched.clear();
    }
}

/// A block: `dims` voxels (x fastest) whose voxel (0, 0, 0) is level voxel `origin`; the cells it
/// owns have lower corners in `[lo, hi)` (block-local). Cells whose upper corner leaves the block
/// (a brick without apron) take their values from `outside`.
pub struct Block<'a, T> {
    /// The voxels, or `None` for a uniform block.
    pub voxels: Option<&'a [T]>,
    /// The value of a uniform block.
    pub uniform: f32,
    /// Voxels per axis.
    pub dims: [usize; 3],
    /// Level coordinates of voxel (0, 0, 0).
    pub origin: [i64; 3],
    /// Owned cells, block-local lower corners.
    pub lo: [usize; 3],
    /// See `lo`.
    pub hi: [usize; 3],
    /// Macro-cell ranges over the block (8 voxels a side from 0), to trim runs.
    pub macro_cells: Option<&'a brickvol_store::MacroCells>,
}

/// What extraction needs besides the block: the isovalue, the method, the level's voxel counts
/// (for global edge keys and clamping) and its world grid (for positions and normals).
#[derive(Clone, Copy, Debug)]
pub struct Frame<'g> {
    /// The isovalue.
    pub iso: f32,
    /// The method.
    pub method: Method,
    /// Voxels of the level.
    pub level_dims: [usize; 3],
    /// The level's grid in world units.
    pub grid: &'g Grid,
    /// Whether to compute normals.
    pub normals: bool,
}

/// Per-thread buffers reused from block to block, and what the thread made.
#[derive(Default)]
pub struct Scratch {
    planes: [Slots; 2],
    slab: Slots,
    tube: Vec<[u8; 3]>,
    /// Per voxel row of the planes z = k and z = k + 1 (by parity), the two-bit codes
    /// `inside(i) | inside(i + 1) << 1`, made once a row and shared by the four cell rows it
    /// bounds; whether each row is made.
    codes: [Vec<u8>; 2],
    coded: [Vec<bool>; 2],
    bits: Vec<u8>,
    /// The blocks extracted so far.
    pub out: BlockMesh,
}

struct Ctx<'a, 'f, T> {
    b: &'a Block<'a, T>,
    f: &'f Frame<'f>,
    outside: &'a mut dyn FnMut([i64; 3]) -> f32,
    // Border of the owned lattice points, level coordinates.
    dlo: [i64; 3],
    dhi: [i64; 3],
    /// Points per row of the plane tables.
    nx: usize,
    ny: usize,
    lo: [usize; 3],
    /// The block's first vertex in the output: ids are local to the block.
    base: usize,
    /// 1 / the grid's spacing, for normals.
    inv_spacing: [f32; 3],
}

impl<T: Scalar> Ctx<'_, '_, T> {
    /// The value at block-local lattice point `p` (may be outside the block).
    #[inline]
    fn value(&mut self, p: [i64; 3]) -> f32 {
        let d = self.b.dims;
        if (0..3).all(|a| p[a] >= 0 && (p[a] as usize) < d[a]) {
            match self.b.voxels {
                Some(v) => {
                    v[(p[2] as usize * d[1] + p[1] as usize) * d[0] + p[0] as usize].to_f32()
                }
                None => self.b.uniform,
            }
        } else {
            let o = self.b.origin;
            let dims = self.f.level_dims;
            let q: [i64; 3] = std::array::from_fn(|a| (p[a] + o[a]).clamp(0, dims[a] as i64 - 1));
            // Inside the block after clamping (the level's border): read it here.
            let local: [i64; 3] = std::array::from_fn(|a| q[a] - o[a]);
            if (0..3).all(|a| local[a] >= 0 && (local[a] as usize) < d[a]) {
                return self.value(local);
            }
            (self.outside)(q)
        }
    }

    /// Central-difference gradient per level voxel at block-local lattice point `p`, with the
    /// level's edges clamped (in f32, as the fast path of [`Ctx::make_vertex`]).
    fn gradient(&mut self, p: [i64; 3]) -> [f32; 3] {
        let o = self.b.origin;
        let dims = self.f.level_dims;
        std::array::from_fn(|a| {
            let (mut lo, mut hi) = (p, p);
            // Clamp in level coordinates, as the unbricked level does.
            lo[a] = (p[a] + o[a] - 1).max(0) - o[a];
            hi[a] = (p[a] + o[a] + 1).min(dims[a] as i64 - 1) - o[a];
            (self.value(hi) - self.value(lo)) * 0.5
        })
    }

    /// A vertex inside cell `c` (block-local lower corner) at cell-local `r`, with the normal of
    /// the cell's trilinear interpolant: a tube's ring, owned by the cell alone.
    fn free_vertex(&mut self, c: [i64; 3], r: [f64; 3], v: &[f32; 8], out: &mut BlockMesh) -> u32 {
        let o = self.b.origin;
        let level: [f64; 3] = std::array::from_fn(|a| (c[a] + o[a]) as f64 + r[a]);
        let id = (out.mesh.positions.len() - self.base) as u32;
        out.mesh
            .positions
            .push(self.f.grid.world(level).map(|x| x as f32));
        if self.f.normals {
            let g = cell::cell_gradient(v, r);
            let g: [f64; 3] = std::array::from_fn(|a| g[a] / self.f.grid.spacing[a]);
            out.mesh.normals.push(crate::mesh::unit_down(g));
        }
        id
    }

    /// The vertex on the lattice edge of `kind` from block-local point `p`, made once.
    #[inline]
    fn vertex(
        &mut self,
        p: [i64; 3],
        kind: u8,
        planes: &mut [Slots; 2],
        slab: &mut Slots,
        out: &mut BlockMesh,
    ) -> u32 {
        let (in_plane, slot) = KIND_SLOT[kind as usize];
        let (x, y) = (
            (p[0] - self.lo[0] as i64) as usize,
            (p[1] - self.lo[1] as i64) as usize,
        );
        let cell = y * self.nx + x;
        let (table, at) = if in_plane {
            (&mut planes[(p[2] as usize) & 1], cell * PLANE_KINDS + slot)
        } else {
            (&mut *slab, cell * SLAB_KINDS + slot)
        };
        let id = table.ids[at];
        if id != u32::MAX {
            return id;
        }
        table.touched.push(at as u32);
        self.make_vertex(p, kind, in_plane, at, planes, slab, out)
    }

    /// Makes the vertex of [`Ctx::vertex`] and enters it in its table.
    #[inline(never)]
    #[allow(clippy::too_many_arguments)]
    fn make_vertex(
        &mut self,
        p: [i64; 3],
        kind: u8,
        in_plane: bool,
        at: usize,
        planes: &mut [Slots; 2],
        slab: &mut Slots,
        out: &mut BlockMesh,
    ) -> u32 {
        let step = KIND_STEP[kind as usize];
        let q: [i64; 3] = std::array::from_fn(|a| p[a] + step[a]);
        let d = self.b.dims;
        // Fast path: both ends and their central-difference neighbours inside the block, read
        // straight from the voxels (at the level's border the apron holds clamped copies, so
        // this equals the clamped slow path bit for bit).
        let fast = self
            .b
            .voxels
            .filter(|_| (0..3).all(|a| p[a] >= 1 && (q[a] + 1) < d[a] as i64));
        let (va, vb, grads) = match fast {
            Some(vox) => {
                let s = [1usize, d[0], d[0] * d[1]];
                let base = (p[2] as usize * d[1] + p[1] as usize) * d[0] + p[0] as usize;
                let qb = base + (0..3).map(|a| step[a] as usize * s[a]).sum::<usize>();
                let v = |i: usize| vox[i].to_f32();
                let g = |c: usize| -> [f32; 3] {
                    std::array::from_fn(|a| (v(c + s[a]) - v(c - s[a])) * 0.5)
                };
                let grads = self.f.normals.then(|| (g(base), g(qb)));
                (v(base), v(qb), grads)
            }
            None => {
                let (va, vb) = (self.value(p), self.value(q));
                let grads = self.f.normals.then(|| (self.gradient(p), self.gradient(q)));
                (va, vb, grads)
            }
        };
        let t = cell::crossing(va, vb, self.f.iso);
        let o = self.b.origin;
        let level: [f64; 3] = std::array::from_fn(|a| (p[a] + o[a]) as f64 + t * step[a] as f64);
        let w = self.f.grid.world(level);
        let id = (out.mesh.positions.len() - self.base) as u32;
        out.mesh.positions.push(w.map(|v| v as f32));
        if let Some((ga, gb)) = grads {
            // In f32 throughout (a unit normal needs no more; measured 8% of a thread's time
            // against f64), one reciprocal square root.
            let tf = t as f32;
            let g: [f32; 3] =
                std::array::from_fn(|a| (ga[a] + tf * (gb[a] - ga[a])) * self.inv_spacing[a]);
            let n2 = g[0] * g[0] + g[1] * g[1] + g[2] * g[2];
            out.mesh.normals.push(if n2 > 0.0 && n2.is_finite() {
                let r = -1.0 / n2.sqrt();
                g.map(|v| v * r)
            } else {
                [0.0; 3]
            });
        }
        let gp: [i64; 3] = std::array::from_fn(|a| p[a] + o[a]);
        let border = |a: usize| gp[a] == self.dlo[a] || gp[a] == self.dhi[a];
        let shared = match kind {
            0..=2 => (0..3).any(|b| b != kind as usize && border(b)),
            3..=5 => border(kind as usize - 3),
            _ => false,
        };
        if shared {
            let d = self.f.level_dims;
            let lin = (gp[2] as u64 * d[1] as u64 + gp[1] as u64) * d[0] as u64 + gp[0] as u64;
            out.shared.push((id, lin << 3 | u64::from(kind)));
        }
        let table = if in_plane {
            &mut planes[(p[2] as usize) & 1]
        } else {
            slab
        };
        table.ids[at] = id;
        id
    }
}

/// Whether a value can take part in a surface (finite).
#[inline]
fn finite8(v: &[f32; 8]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Extracts the isosurface of the cells `block` owns, appending it to `scratch.out` as block
/// `index` of the merge.
pub fn extract_block<T: Scalar>(
    block: &Block<'_, T>,
    index: usize,
    frame: &Frame<'_>,
    outside: &mut dyn FnMut([i64; 3]) -> f32,
    scratch: &mut Scratch,
) {
    let start = BlockRange {
        index,
        vertices: scratch.out.mesh.positions.len()..0,
        triangles: scratch.out.mesh.triangles.len()..0,
        shared: scratch.out.shared.len()..0,
    };
    extract_cells(block, frame, outside, scratch);
    let out = &mut scratch.out;
    out.blocks.push(BlockRange {
        vertices: start.vertices.start..out.mesh.positions.len(),
        triangles: start.triangles.start..out.mesh.triangles.len(),
        shared: start.shared.start..out.shared.len(),
        ..start
    });
}

fn extract_cells<T: Scalar>(
    block: &Block<'_, T>,
    frame: &Frame<'_>,
    outside: &mut dyn FnMut([i64; 3]) -> f32,
    scratch: &mut Scratch,
) {
    let (lo, hi) = (block.lo, block.hi);
    if (0..3).any(|a| lo[a] >= hi[a]) {
        return;
    }
    let o = block.origin;
    let mut ctx = Ctx {
        b: block,
        f: frame,
        outside,
        dlo: std::array::from_fn(|a| lo[a] as i64 + o[a]),
        dhi: std::array::from_fn(|a| hi[a] as i64 + o[a]),
        nx: hi[0] - lo[0] + 1,
        ny: hi[1] - lo[1] + 1,
        lo,
        base: scratch.out.mesh.positions.len(),
        inv_spacing: frame.grid.spacing.map(|s| (1.0 / s) as f32),
    };
    let points = ctx.nx * ctx.ny;
    let Scratch {
        planes,
        slab,
        tube,
        codes,
        coded,
        bits,
        out,
    } = scratch;
    for p in planes.iter_mut() {
        p.reset(points * PLANE_KINDS);
    }
    slab.reset(points * SLAB_KINDS);

    let tables = Tables::get();
    let iso = frame.iso;
    let is_float = T::TYPE == ScalarType::F32;
    // Cells whose 8 corners are in the block.
    let fast_hi: [usize; 3] = std::array::from_fn(|a| hi[a].min(block.dims[a] - 1));
    let d = block.dims;

    // Emits the triangles of one cell with lower corner `c` (block-local), case `case`, values `v`.
    let emit = |ctx: &mut Ctx<'_, '_, T>,
                planes: &mut [Slots; 2],
                slab: &mut Slots,
                out: &mut BlockMesh,
                tube: &mut Vec<[u8; 3]>,
                c: [i64; 3],
                case: u8,
                v: &[f32; 8]| {
        out.counts.cells_active += 1;
        let mut put = |ctx: &mut Ctx<'_, '_, T>, out: &mut BlockMesh, r: EdgeRef| {
            let p = [
                c[0] + i64::from(r.lo & 1),
                c[1] + i64::from(r.lo >> 1 & 1),
                c[2] + i64::from(r.lo >> 2 & 1),
            ];
            ctx.vertex(p, r.kind, planes, slab, out)
        };
        let cube_edge = |e: u8| EdgeRef {
            lo: EDGE_LO[e as usize],
            kind: edge_axis(e as usize) as u8,
        };
        match frame.method {
            Method::Tetra => {
                let tt = TetTables::get();
                for (t, tet) in TETS.iter().enumerate() {
                    let mut tc = 0u8;
                    for (i, &k) in tet.iter().enumerate() {
                        tc |= ((v[k as usize] >= iso) as u8) << i;
                    }
                    for tri in &tt.tris[t * 16 + tc as usize] {
                        let ids = tri.map(|r| put(ctx, out, r));
                        out.mesh.triangles.push(ids);
                    }
                }
            }
            method => {
                let joined = tables.joined(case, v, iso, method);
                let entry = tables.entry(case, joined);
                let tunnel = if method == Method::Mc33 && entry.loops.len() >= 2 {
                    let a: [f64; 8] = v.map(|x| f64::from(x) - f64::from(iso));
                    cell::interior_join(&a, joined, &entry.loops)
                } else {
                    None
                };
                if let (None, Some(edges)) = (&tunnel, &entry.edges) {
                    // The common case: one vertex per crossed edge, triangles by edge.
                    let mut ids = [0u32; 12];
                    for &e in edges.iter() {
                        ids[e as usize] = put(ctx, out, cube_edge(e));
                    }
                    out.mesh
                        .triangles
                        .extend(entry.tris.iter().map(|t| t.map(|e| ids[e as usize])));
                    return;
                }
                let mut tris: &[[u8; 3]] = &entry.tris;
                let mut ring = [[0.0f64; 3]; cell::RING];
                let mut ring_n = 0;
                if let Some(tunnel) = tunnel {
                    tube.clear();
                    let mut r = Vec::with_capacity(cell::RING);
                    cell::tube(&entry.loops, &tunnel, v, iso, tube, &mut r);
                    ring_n = r.len();
                    ring[..ring_n].copy_from_slice(&r);
                    out.counts.tunnels += 1;
                    tris = tube;
                }
                // The cell's vertices by edge, ring point or loop centre (the last two belong to
                // this cell alone): made or found on first use.
                let mut extra = [u32::MAX; 32];
                for tri in tris {
                    let ids = tri.map(|e| {
                        // Each edge of the cell looked up once, however many triangles use it.
                        if e < cell::RING_BASE && extra[e as usize] == u32::MAX {
                            extra[e as usize] = put(ctx, out, cube_edge(e));
                        }
                        if extra[e as usize] == u32::MAX {
                            let r = if e < cell::CENTRE_BASE {
                                debug_assert!(((e - cell::RING_BASE) as usize) < ring_n);
                                ring[(e - cell::RING_BASE) as usize]
                            } else {
                                let l = &entry.loops[(e - cell::CENTRE_BASE) as usize];
                                let mut c = [0.0; 3];
                                for &x in l.iter() {
                                    let p = cell::edge_point(x as usize, v, iso);
                                    (0..3).for_each(|a| c[a] += p[a] / l.len() as f64);
                                }
                                c
                            };
                            extra[e as usize] = ctx.free_vertex(c, r, v, out);
                        }
                        extra[e as usize]
                    });
                    out.mesh.triangles.push(ids);
                }
            }
        }
    };

    // Macro-cell rows (along x) with no cell that can cross: their voxel rows are skipped at
    // one test (a thin surface leaves most rows of an active brick so).
    let row_active: Vec<bool> = match block.macro_cells {
        Some(m) => {
            let n = m.cells;
            (0..n[1] * n[2])
                .map(|r| {
                    (0..n[0]).any(|cx| {
                        let at = r * n[0] + cx;
                        m.min[at] < iso && iso <= m.max[at]
                    })
                })
                .collect()
        }
        None => Vec::new(),
    };
    for c in codes.iter_mut() {
        c.clear();
        c.resize(d[0] * d[1], 0);
    }
    for f in coded.iter_mut() {
        f.clear();
        f.resize(d[1], false);
    }
    bits.clear();
    bits.resize(d[0], 0);
    // Makes the codes of voxel row `jj` of plane `z` (once per layer pair).
    let code_row = |codes: &mut [Vec<u8>; 2],
                    coded: &mut [Vec<bool>; 2],
                    bits: &mut [u8],
                    vox: &[T],
                    z: usize,
                    jj: usize| {
        let slot = z & 1;
        if coded[slot][jj] {
            return;
        }
        let row = &vox[(z * d[1] + jj) * d[0]..(z * d[1] + jj + 1) * d[0]];
        for (b, v) in bits.iter_mut().zip(row) {
            *b = (v.to_f32() >= iso) as u8;
        }
        let c = &mut codes[slot][jj * d[0]..(jj + 1) * d[0]];
        for i in 0..d[0] - 1 {
            c[i] = bits[i] | bits[i + 1] << 1;
        }
        coded[slot][jj] = true;
    };
    for k in lo[2]..hi[2] {
        // Plane k + 1 and the slab between are new.
        if k > lo[2] {
            planes[(k + 1) & 1].clear();
            slab.clear();
            coded[(k + 1) & 1].fill(false);
        }
        for j in lo[1]..hi[1] {
            let fast_row = k < fast_hi[2] && j < fast_hi[1];
            let mut x = lo[0];
            if fast_row {
                if let Some(vox) = block.voxels {
                    let row = |jj: usize, kk: usize| {
                        &vox[(kk * d[1] + jj) * d[0]..(kk * d[1] + jj + 1) * d[0]]
                    };
                    let (r00, r10, r01, r11) =
                        (row(j, k), row(j + 1, k), row(j, k + 1), row(j + 1, k + 1));
                    let end = fast_hi[0];
                    if let Some(m) = block.macro_cells {
                        let (cy, cz) = ((j / 8).min(m.cells[1] - 1), (k / 8).min(m.cells[2] - 1));
                        if !row_active[cz * m.cells[1] + cy] {
                            out.counts.cells_trimmed += end.saturating_sub(x) as u64;
                            x = end.max(x);
                        }
                    }
                    if x < end {
                        for (z, jj) in [(k, j), (k, j + 1), (k + 1, j), (k + 1, j + 1)] {
                            code_row(codes, coded, bits, vox, z, jj);
                        }
                    }
                    let (ck, ck1) = (&codes[k & 1], &codes[(k + 1) & 1]);
                    let c00 = &ck[j * d[0]..(j + 1) * d[0]];
                    let c10 = &ck[(j + 1) * d[0]..(j + 2) * d[0]];
                    let c01 = &ck1[j * d[0]..(j + 1) * d[0]];
                    let c11 = &ck1[(j + 1) * d[0]..(j + 2) * d[0]];
                    while x < end {
                        // The run to the end of this macro-cell.
                        let run_end = ((x / 8 + 1) * 8).min(end);
                        if let Some(m) = block.macro_cells {
                            let at = m.index([x / 8, j / 8, k / 8].map(|c| c.min(m.cells[0] - 1)));
                            if !(m.min[at] < iso && iso <= m.max[at]) {
                                out.counts.cells_trimmed += (run_end - x) as u64;
                                x = run_end;
                                continue;
                            }
                        }
                        out.counts.cells_classified += (run_end - x) as u64;
                        // The run's cases from the rows' codes; a run of all-inside or
                        // all-outside cells is left at one comparison.
                        let n = run_end - x;
                        // Eight codes at a time as one word (a code is 2 bits, so the shifted
                        // rows never carry between bytes): built in a register, since eight
                        // byte stores read back as a word stall on store forwarding.
                        let word8 = |c: &[u8]| match c.get(x..x + 8) {
                            Some(b) => u64::from_le_bytes(b.try_into().expect("8 bytes")),
                            None => (0..n).fold(0, |w, t| w | u64::from(c[x + t]) << (8 * t)),
                        };
                        let word = word8(c00) | word8(c10) << 2 | word8(c01) << 4 | word8(c11) << 6;
                        let full = if n == 8 {
                            u64::MAX
                        } else {
                            (1u64 << (8 * n)) - 1
                        };
                        let word = word & full;
                        if word == 0 || word == full {
                            x = run_end;
                            continue;
                        }
                        for t in 0..n {
                            let case = (word >> (8 * t)) as u8;
                            let i = x + t;
                            if case == 0 || case == 255 {
                                continue;
                            }
                            let v = [
                                r00[i].to_f32(),
                                r00[i + 1].to_f32(),
                                r10[i].to_f32(),
                                r10[i + 1].to_f32(),
                                r01[i].to_f32(),
                                r01[i + 1].to_f32(),
                                r11[i].to_f32(),
                                r11[i + 1].to_f32(),
                            ];
                            if is_float && !finite8(&v) {
                                out.counts.cells_non_finite += 1;
                                continue;
                            }
                            emit(
                                &mut ctx,
                                planes,
                                slab,
                                out,
                                tube,
                                [i as i64, j as i64, k as i64],
                                case,
                                &v,
                            );
                        }
                        x = run_end;
                    }
                } else {
                    // A uniform block: nothing crosses inside it.
                    out.counts.cells_trimmed += fast_hi[0].saturating_sub(x) as u64;
                    x = fast_hi[0].max(x);
                }
            }
            // The rest of the row: cells with corners outside the block.
            for i in x..hi[0] {
                out.counts.cells_classified += 1;
                let c = [i as i64, j as i64, k as i64];
                let v: [f32; 8] = std::array::from_fn(|n| {
                    ctx.value([
                        c[0] + (n & 1) as i64,
                        c[1] + (n >> 1 & 1) as i64,
                        c[2] + (n >> 2 & 1) as i64,
                    ])
                });
                let mut case = 0u8;
                for (n, &x) in v.iter().enumerate() {
                    case |= ((x >= iso) as u8) << n;
                }
                if case == 0 || case == 255 {
                    continue;
                }
                if !finite8(&v) {
                    out.counts.cells_non_finite += 1;
                    continue;
                }
                emit(&mut ctx, planes, slab, out, tube, c, case, &v);
            }
        }
    }
}

/// One block's part of a [`BlockMesh`].
struct View<'a> {
    pos: &'a [[f32; 3]],
    nrm: &'a [[f32; 3]],
    tris: &'a [[u32; 3]],
    shared: &'a [(u32, u64)],
}

/// Where merged vertices and triangles go, batch after batch, in their final order: a
/// [`Mesh`] in memory, or files written as they come (the CLI's), so that a surface larger than
/// memory never has to be held.
pub trait MeshSink {
    /// New vertices (numbered on from those already given); `normals` is empty or as long as
    /// `positions`.
    fn vertices(&mut self, positions: &[[f32; 3]], normals: &[[f32; 3]]) -> std::io::Result<()>;
    /// New triangles (indices into every vertex given so far).
    fn triangles(&mut self, triangles: &[[u32; 3]]) -> std::io::Result<()>;
    /// Room for `vertices` new vertices (with `normals` normals, 0 or as many) and `triangles`
    /// new triangles to be written in place, in parallel, instead of through [`MeshSink::vertices`]
    /// and [`MeshSink::triangles`]; `None` (the default) when the sink has no such room.
    fn room(&mut self, _vertices: usize, _normals: usize, _triangles: usize) -> Option<Room<'_>> {
        None
    }
    /// Whether the sink keeps everything in memory anyway, so that batching the extraction
    /// would bound nothing (it is then done in one batch, the fastest).
    fn holds_everything(&self) -> bool {
        false
    }
}

/// Slices of a sink's own buffers for [`MeshSink::room`]: positions, normals, triangles.
pub type Room<'a> = (&'a mut [[f32; 3]], &'a mut [[f32; 3]], &'a mut [[u32; 3]]);

impl MeshSink for Mesh {
    fn vertices(&mut self, positions: &[[f32; 3]], normals: &[[f32; 3]]) -> std::io::Result<()> {
        self.positions.extend_from_slice(positions);
        self.normals.extend_from_slice(normals);
        Ok(())
    }
    fn triangles(&mut self, triangles: &[[u32; 3]]) -> std::io::Result<()> {
        self.triangles.extend_from_slice(triangles);
        Ok(())
    }
    fn room(&mut self, vertices: usize, normals: usize, triangles: usize) -> Option<Room<'_>> {
        let (v, n, t) = (
            self.positions.len(),
            self.normals.len(),
            self.triangles.len(),
        );
        // Into an empty mesh: zeroed allocations (pages the parallel fill touches first, huge
        // where the kernel has them).
        fn grow<T: Copy>(x: &mut Vec<T>, by: usize, zero: T) {
            if x.is_empty() {
                *x = crate::zeroed::zeroed_vec(by, zero);
            } else {
                x.resize(x.len() + by, zero);
            }
        }
        grow(&mut self.positions, vertices, [0.0; 3]);
        grow(&mut self.normals, normals, [0.0; 3]);
        grow(&mut self.triangles, triangles, [0; 3]);
        Some((
            &mut self.positions[v..],
            &mut self.normals[n..],
            &mut self.triangles[t..],
        ))
    }
    fn holds_everything(&self) -> bool {
        true
    }
}

/// Errors of [`Merger::merge`].
#[derive(Debug)]
pub enum MergeError {
    /// The sink failed.
    Sink(std::io::Error),
    /// More vertices than 32-bit indices reach.
    TooManyVertices(u64),
}

/// Joins blocks into one mesh, batch after batch: a border vertex whose edge key was seen
/// before (in this batch or an earlier one) is the first block's vertex, every other vertex is
/// kept, triangles are renumbered, and what is final goes to a [`MeshSink`]. Only the keys of
/// border vertices are remembered between batches.
pub struct Merger {
    owner: std::collections::HashMap<u64, u32, KeyHash>,
    next: u64,
    /// Buffers reused from batch to batch.
    pos: Vec<[f32; 3]>,
    nrm: Vec<[f32; 3]>,
    tris: Vec<[u32; 3]>,
    /// Cell counters of every block merged.
    pub counts: CellCounts,
    /// Area of every triangle merged (world units², f64).
    pub area: f64,
    /// Signed enclosed volume about `reference` (exact for a closed surface).
    pub volume: f64,
    /// The point volumes are taken about (near the data keeps precision).
    pub reference: [f64; 3],
    /// Blocks merged, and how many of them had no triangle.
    pub blocks: u64,
    /// See `blocks`.
    pub empty_blocks: u64,
}

impl Merger {
    /// A merger whose volumes are taken about `reference`.
    pub fn new(reference: [f64; 3]) -> Merger {
        Merger {
            owner: std::collections::HashMap::with_hasher(KeyHash),
            next: 0,
            pos: Vec::new(),
            nrm: Vec::new(),
            tris: Vec::new(),
            counts: CellCounts::default(),
            area: 0.0,
            volume: 0.0,
            reference,
            blocks: 0,
            empty_blocks: 0,
        }
    }

    /// Vertices given to the sink so far.
    pub fn vertices(&self) -> u64 {
        self.next
    }

    /// Border keys remembered (what the merger holds between batches).
    pub fn keys(&self) -> usize {
        self.owner.len()
    }

    /// Merges the blocks of `parts` in the order of their indices (every index after those of
    /// earlier batches) into `sink`.
    pub fn merge(
        &mut self,
        parts: &[&BlockMesh],
        sink: &mut dyn MeshSink,
    ) -> Result<(), MergeError> {
        use rayon::prelude::*;
        for p in parts {
            self.counts.add(&p.counts);
        }
        let with_normals = parts
            .iter()
            .all(|p| p.mesh.normals.len() == p.mesh.positions.len());
        let mut order: Vec<(usize, &BlockMesh, &BlockRange)> = parts
            .iter()
            .flat_map(|&p| p.blocks.iter().map(move |r| (r.index, p, r)))
            .collect();
        order.sort_by_key(|x| x.0);
        let blocks: Vec<View<'_>> = order
            .iter()
            .map(|&(_, p, r)| View {
                pos: &p.mesh.positions[r.vertices.clone()],
                nrm: if with_normals {
                    &p.mesh.normals[r.vertices.clone()]
                } else {
                    &[]
                },
                tris: &p.mesh.triangles[r.triangles.clone()],
                shared: &p.shared[r.shared.clone()],
            })
            .collect();
        self.blocks += blocks.len() as u64;
        self.empty_blocks += blocks.iter().filter(|b| b.tris.is_empty()).count() as u64;
        // Pass 1, in order: which border vertices are earlier ones'. Duplicates are marked by
        // their owner's global id with the top bit set until numbers are known.
        let mut dups: Vec<Vec<(u32, u32)>> = vec![Vec::new(); blocks.len()];
        let mut kept = Vec::with_capacity(blocks.len());
        let mut first = Vec::with_capacity(blocks.len());
        let mut next = self.next;
        for (bi, b) in blocks.iter().enumerate() {
            first.push(next);
            // Kept vertices of this block are numbered in local order from `next`; a border
            // vertex's number is its rank among them, so the border ones are ranked first.
            let mut is_dup = Vec::new();
            for &(local, key) in b.shared {
                if let Some(&g) = self.owner.get(&key) {
                    dups[bi].push((local, g));
                    is_dup.push(local);
                }
            }
            is_dup.sort_unstable();
            // The global number of a kept local vertex i: first + i − (duplicates below i).
            for &(local, key) in b.shared {
                if is_dup.binary_search(&local).is_err() {
                    let below = is_dup.partition_point(|&d| d < local) as u64;
                    let g = first[bi] + u64::from(local) - below;
                    self.owner.insert(key, g as u32);
                }
            }
            let k = b.pos.len() - dups[bi].len();
            kept.push(k);
            next += k as u64;
        }
        if next > u64::from(u32::MAX) {
            return Err(MergeError::TooManyVertices(next));
        }
        // Pass 2, in parallel: each block's local → global map, its kept vertices and
        // renumbered triangles into the batch's buffers, its area and volume.
        let (v, t): (usize, usize) = (kept.iter().sum(), blocks.iter().map(|b| b.tris.len()).sum());
        let nv = if with_normals { v } else { 0 };
        // Straight into the sink's buffers where it offers them (a mesh in memory), else into
        // the batch's buffers, handed over at the end.
        let direct = sink.room(v, nv, t);
        let in_place = direct.is_some();
        let (mut pr, mut nr, mut tr): Room<'_> = match direct {
            Some(room) => room,
            None => {
                self.pos.clear();
                self.pos.resize(v, [0.0; 3]);
                self.nrm.clear();
                self.nrm.resize(nv, [0.0; 3]);
                self.tris.clear();
                self.tris.resize(t, [0; 3]);
                (&mut self.pos, &mut self.nrm, &mut self.tris)
            }
        };
        let mut pos_parts = Vec::with_capacity(blocks.len());
        let mut nrm_parts = Vec::with_capacity(blocks.len());
        let mut tri_parts = Vec::with_capacity(blocks.len());
        for (b, k) in blocks.iter().zip(&kept) {
            let (a, rest) = pr.split_at_mut(*k);
            pos_parts.push(a);
            pr = rest;
            let (a, rest) = nr.split_at_mut(if with_normals { *k } else { 0 });
            nrm_parts.push(a);
            nr = rest;
            let (a, rest) = tr.split_at_mut(b.tris.len());
            tri_parts.push(a);
            tr = rest;
        }
        let reference = self.reference;
        let (area, volume) = blocks
            .par_iter()
            .zip(dups.par_iter())
            .zip(first.par_iter())
            .zip(pos_parts.into_par_iter().zip(nrm_parts).zip(tri_parts))
            .map(|(((b, d), &first), ((pos, nrm), tris))| {
                let mut r = vec![u32::MAX; b.pos.len()];
                for &(local, g) in d {
                    r[local as usize] = g;
                }
                let mut n = 0usize;
                for (i, x) in r.iter_mut().enumerate() {
                    if *x == u32::MAX {
                        *x = (first + n as u64) as u32;
                        pos[n] = b.pos[i];
                        if !nrm.is_empty() {
                            nrm[n] = b.nrm[i];
                        }
                        n += 1;
                    }
                }
                for (dst, src) in tris.iter_mut().zip(b.tris) {
                    *dst = src.map(|i| r[i as usize]);
                }
                // Area and volume (about the reference) in f32 per triangle from its edges,
                // summed in f64: edges are short, so f32 keeps them to a few ulps.
                let reference = reference.map(|x| x as f32);
                // Four running sums each, so that consecutive triangles' additions do not wait
                // on one another.
                let (mut area, mut volume) = ([0.0f64; 4], [0.0f64; 4]);
                for (n, src) in b.tris.iter().enumerate() {
                    let [p, q, s] = src.map(|i| b.pos[i as usize]);
                    let e1 = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
                    let e2 = [s[0] - p[0], s[1] - p[1], s[2] - p[2]];
                    let c = [
                        e1[1] * e2[2] - e1[2] * e2[1],
                        e1[2] * e2[0] - e1[0] * e2[2],
                        e1[0] * e2[1] - e1[1] * e2[0],
                    ];
                    let rel = [
                        p[0] - reference[0],
                        p[1] - reference[1],
                        p[2] - reference[2],
                    ];
                    area[n & 3] += f64::from((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt());
                    volume[n & 3] += f64::from(rel[0] * c[0] + rel[1] * c[1] + rel[2] * c[2]);
                }
                let sum = |x: [f64; 4]| (x[0] + x[1]) + (x[2] + x[3]);
                let (area, volume) = (sum(area) * 0.5, sum(volume) / 6.0);
                (area, volume)
            })
            .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
        self.area += area;
        self.volume += volume;
        self.next = next;
        if !in_place {
            sink.vertices(&self.pos, &self.nrm)
                .map_err(MergeError::Sink)?;
            sink.triangles(&self.tris).map_err(MergeError::Sink)?;
        }
        Ok(())
    }
}

/// A multiply-shift hash for edge keys (our own numbers, not input an attacker chooses): the
/// merge's one sequential step, 3–4× faster than SipHash.
#[derive(Clone, Copy, Default)]
pub struct KeyHash;

impl std::hash::BuildHasher for KeyHash {
    type Hasher = KeyHasher;
    fn build_hasher(&self) -> KeyHasher {
        KeyHasher(0)
    }
}

/// See [`KeyHash`].
pub struct KeyHasher(u64);

impl std::hash::Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        }
    }
    fn write_u64(&mut self, k: u64) {
        let h = (k ^ self.0).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        self.0 = h ^ (h >> 29);
    }
}
