//! Mesh files: [`write_mesh`] writes a [`Mesh`] as PLY (binary little-endian or ASCII), OBJ,
//! legacy VTK POLYDATA (version 3.0, binary big-endian) or STL (binary or ASCII), chosen by
//! [`MeshFormat`]; [`read_mesh`] reads each of them back.
//!
//! Conventions are the mesh's: coordinates in world units, triangles counter-clockwise seen from
//! outside, unit vertex normals pointing out. PLY, OBJ and VTK carry the vertex normals when the
//! mesh has them; STL carries a facet normal computed from each triangle instead (zero when it is
//! degenerate). ASCII floats are printed in their shortest round-trip form, so every format gives
//! the positions back bit for bit.
//!
//! Readers accept more than the writers emit: either encoding of PLY, STL and VTK whichever variant
//! is named; polygons, fan-triangulated; PLY properties of any type and unknown elements; OBJ
//! `a`, `a/b`, `a//c`, `a/b/c` and negative indices (a vertex takes the normal of its first
//! corner); VTK ASCII, 5.x OFFSETS/CONNECTIVITY cells and triangle strips, with vertex and line
//! cells and attributes other than point normals skipped. STL has no shared vertices: exactly
//! equal positions are merged. Input is untrusted: anything malformed or truncated is a
//! [`MeshIoError`] with a line or byte offset, and no count read from a header sizes an
//! allocation before the data behind it has arrived.

use std::fmt;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use crate::mesh::{Mesh, cross, norm, sub};

mod input;
mod obj;
mod ply;
mod stl;
mod vtk;

/// A mesh file format, and for PLY and STL its encoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MeshFormat {
    /// PLY, binary little-endian: compact, read by most tools (ParaView, MeshLab, Blender).
    PlyBinary,
    /// PLY, ASCII.
    PlyAscii,
    /// Wavefront OBJ (ASCII).
    Obj,
    /// Legacy VTK POLYDATA, version 3.0, binary big-endian (what the legacy format requires).
    Vtk,
    /// STL, binary.
    Stl,
    /// STL, ASCII.
    StlAscii,
}

impl MeshFormat {
    /// Every format, binary before ASCII.
    pub const ALL: [MeshFormat; 6] = [
        MeshFormat::PlyBinary,
        MeshFormat::PlyAscii,
        MeshFormat::Obj,
        MeshFormat::Vtk,
        MeshFormat::Stl,
        MeshFormat::StlAscii,
    ];

    /// The format a file name asks for, by its extension (`.ply`, `.obj`, `.vtk`, `.stl`, in any
    /// case); `ascii` picks ASCII PLY or ASCII STL (OBJ is always ASCII, VTK always binary).
    pub fn from_path(path: &Path, ascii: bool) -> Result<MeshFormat, MeshIoError> {
        let extension = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        Ok(match extension.as_deref() {
            Some("ply") if ascii => MeshFormat::PlyAscii,
            Some("ply") => MeshFormat::PlyBinary,
            Some("obj") => MeshFormat::Obj,
            Some("vtk") => MeshFormat::Vtk,
            Some("stl") if ascii => MeshFormat::StlAscii,
            Some("stl") => MeshFormat::Stl,
            _ => {
                return Err(MeshIoError::UnknownExtension {
                    path: path.to_path_buf(),
                    extension: extension.unwrap_or_default(),
                });
            }
        })
    }

    /// The format in words ("binary PLY").
    pub fn name(self) -> &'static str {
        match self {
            MeshFormat::PlyBinary => "binary PLY",
            MeshFormat::PlyAscii => "ASCII PLY",
            MeshFormat::Obj => "OBJ",
            MeshFormat::Vtk => "legacy VTK",
            MeshFormat::Stl => "binary STL",
            MeshFormat::StlAscii => "ASCII STL",
        }
    }

    /// The file extension, without the dot ("ply").
    pub fn extension(self) -> &'static str {
        match self {
            MeshFormat::PlyBinary | MeshFormat::PlyAscii => "ply",
            MeshFormat::Obj => "obj",
            MeshFormat::Vtk => "vtk",
            MeshFormat::Stl | MeshFormat::StlAscii => "stl",
        }
    }
}

impl fmt::Display for MeshFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Where in an input a [`MeshIoError`] was found: a line of a text format, a byte offset in a
/// binary one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Location {
    /// A 1-based line number.
    Line(usize),
    /// A 0-based byte offset.
    Byte(u64),
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Line(n) => write!(f, "line {n}"),
            Location::Byte(n) => write!(f, "byte {n}"),
        }
    }
}

/// Errors of writing and reading meshes.
#[derive(Debug, thiserror::Error)]
pub enum MeshIoError {
    /// The writer or the reader failed.
    #[error("mesh I/O failed: {0}")]
    Io(#[from] std::io::Error),
    /// [`MeshFormat::from_path`] was given a name without a mesh extension.
    #[error(
        "{path}: unknown mesh format {extension:?}; name the file .ply, .obj, .vtk or .stl \
         (PLY and STL are binary unless ASCII is asked for)"
    )]
    UnknownExtension {
        /// The file name.
        path: PathBuf,
        /// Its extension, lower-cased (empty when it has none).
        extension: String,
    },
    /// The mesh is larger than the format's counts or indices can hold.
    #[error(
        "{format} cannot hold this mesh: {reason}; write PLY or OBJ instead, or split the mesh"
    )]
    TooLarge {
        /// The format.
        format: MeshFormat,
        /// Which count overflows, and its limit.
        reason: String,
    },
    /// A triangle uses a vertex the mesh does not have.
    #[error("triangle {triangle} uses vertex {index}, but the mesh has {vertices} vertices")]
    IndexOutOfRange {
        /// The triangle (0-based).
        triangle: usize,
        /// The vertex index it holds.
        index: u64,
        /// The number of vertices.
        vertices: usize,
    },
    /// The mesh has normals, but not one per vertex.
    #[error(
        "the mesh has {normals} normals for {positions} vertices; give one normal per vertex or none"
    )]
    NormalCount {
        /// Normals.
        normals: usize,
        /// Vertices.
        positions: usize,
    },
    /// The input is not in the format, or is damaged.
    #[error("{format}, {at}: {reason}")]
    Malformed {
        /// The format read ("PLY").
        format: &'static str,
        /// Where.
        at: Location,
        /// What is wrong.
        reason: String,
    },
    /// The input ends before the data its header announces.
    #[error("{format}: the input ends early, at {at}, in {what}; the file is truncated")]
    Truncated {
        /// The format read ("PLY").
        format: &'static str,
        /// Where it ends.
        at: Location,
        /// What was being read.
        what: String,
    },
}

/// Writes `mesh` to `w` in `format`, buffered (pass `w` unbuffered or buffered, as is convenient).
/// The mesh is checked first, so nothing is written for a mesh the format cannot hold, one whose
/// triangles use missing vertices, or one with some but not all normals.
pub fn write_mesh(mesh: &Mesh, format: MeshFormat, w: &mut impl Write) -> Result<(), MeshIoError> {
    check(mesh, format)?;
    write_source(&mut &*mesh, format, w)
}

/// A callback taking runs of positions and their normals.
pub type VertexRuns<'a> = dyn FnMut(&[[f32; 3]], &[[f32; 3]]) -> Result<(), MeshIoError> + 'a;
/// A callback taking runs of triangles.
pub type TriangleRuns<'a> = dyn FnMut(&[[u32; 3]]) -> Result<(), MeshIoError> + 'a;
/// A callback taking runs of positions or of normals.
pub type VectorRuns<'a> = dyn FnMut(&[[f32; 3]]) -> Result<(), MeshIoError> + 'a;

/// What the writers read, run after run in order: a [`Mesh`] in memory, or a mesh streamed to
/// files as it was made (`brickvol iso`), which is never held whole (STL, whose facets repeat
/// their corners, holds the positions).
pub trait MeshSource {
    /// Vertices.
    fn vertex_count(&self) -> usize;
    /// Triangles.
    fn triangle_count(&self) -> usize;
    /// Whether there is one normal per vertex.
    fn has_normals(&self) -> bool;
    /// Calls `f` with consecutive runs of positions and their normals (empty without normals).
    fn vertices(&mut self, f: &mut VertexRuns<'_>) -> Result<(), MeshIoError>;
    /// Calls `f` with consecutive runs of triangles, every index checked against the vertices.
    fn triangles(&mut self, f: &mut TriangleRuns<'_>) -> Result<(), MeshIoError>;
    /// Positions alone.
    fn positions(&mut self, f: &mut VectorRuns<'_>) -> Result<(), MeshIoError> {
        self.vertices(&mut |p, _| f(p))
    }
    /// Normals alone.
    fn normals(&mut self, f: &mut VectorRuns<'_>) -> Result<(), MeshIoError> {
        self.vertices(&mut |_, n| f(n))
    }
}

impl MeshSource for &Mesh {
    fn vertex_count(&self) -> usize {
        self.positions.len()
    }
    fn triangle_count(&self) -> usize {
        self.triangles.len()
    }
    fn has_normals(&self) -> bool {
        !self.normals.is_empty()
    }
    fn vertices(&mut self, f: &mut VertexRuns<'_>) -> Result<(), MeshIoError> {
        f(&self.positions, &self.normals)
    }
    fn triangles(&mut self, f: &mut TriangleRuns<'_>) -> Result<(), MeshIoError> {
        f(&self.triangles)
    }
}

/// A mesh spooled to two files as it is made (a [`crate::MeshSink`]): vertex records (position,
/// then normal when there are normals; f32 little-endian) and triangles (u32 little-endian), so
/// that a surface larger than memory can be written in any format afterwards
/// ([`Spool::finish`] → [`SpooledMesh`], a [`MeshSource`]). The files are removed when the
/// spool or the spooled mesh is dropped.
pub struct Spool {
    files: SpoolFiles,
    vertices: std::io::BufWriter<std::fs::File>,
    triangles: std::io::BufWriter<std::fs::File>,
    counts: (usize, usize),
    normals: Option<bool>,
}

/// The two files, removed on drop.
struct SpoolFiles {
    vertices: PathBuf,
    triangles: PathBuf,
}

impl Drop for SpoolFiles {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.vertices);
        let _ = std::fs::remove_file(&self.triangles);
    }
}

impl Spool {
    /// A spool whose files are `PREFIX.vertices` and `PREFIX.triangles` (created, truncated).
    pub fn create(prefix: &Path) -> std::io::Result<Spool> {
        let name = |ext: &str| {
            let mut p = prefix.as_os_str().to_owned();
            p.push(ext);
            PathBuf::from(p)
        };
        let (vpath, tpath) = (name(".vertices"), name(".triangles"));
        let open = |p: &Path| {
            std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .create_new(true)
                .open(p)
                .map(|f| std::io::BufWriter::with_capacity(1 << 20, f))
        };
        // Only files this call made are removed (create_new refuses a name that exists, and that
        // file is not ours to delete).
        let vertices = open(&vpath)?;
        let triangles = match open(&tpath) {
            Ok(t) => t,
            Err(e) => {
                drop(vertices);
                let _ = std::fs::remove_file(&vpath);
                return Err(e);
            }
        };
        let files = SpoolFiles {
            vertices: vpath,
            triangles: tpath,
        };
        Ok(Spool {
            files,
            vertices,
            triangles,
            counts: (0, 0),
            normals: None,
        })
    }

    /// Ends the writing; the mesh can now be read back.
    pub fn finish(self) -> std::io::Result<SpooledMesh> {
        let Spool {
            files,
            vertices,
            triangles,
            counts,
            normals,
        } = self;
        let vertices = vertices.into_inner().map_err(|e| e.into_error())?;
        let triangles = triangles.into_inner().map_err(|e| e.into_error())?;
        Ok(SpooledMesh {
            _files: files,
            vertices,
            triangles,
            counts,
            normals: normals.unwrap_or(false),
        })
    }
}

impl crate::MeshSink for Spool {
    fn vertices(&mut self, positions: &[[f32; 3]], normals: &[[f32; 3]]) -> std::io::Result<()> {
        let with = !normals.is_empty();
        if *self.normals.get_or_insert(with) != with && !positions.is_empty() {
            return Err(std::io::Error::other(
                "some vertices have normals and some not",
            ));
        }
        for (i, p) in positions.iter().enumerate() {
            for c in p {
                self.vertices.write_all(&c.to_le_bytes())?;
            }
            if with {
                for c in &normals[i] {
                    self.vertices.write_all(&c.to_le_bytes())?;
                }
            }
        }
        self.counts.0 += positions.len();
        Ok(())
    }

    fn triangles(&mut self, triangles: &[[u32; 3]]) -> std::io::Result<()> {
        for t in triangles {
            for i in t {
                self.triangles.write_all(&i.to_le_bytes())?;
            }
        }
        self.counts.1 += triangles.len();
        Ok(())
    }
}

/// A mesh read back from a [`Spool`], run after run (64 Ki records at a time).
pub struct SpooledMesh {
    _files: SpoolFiles,
    vertices: std::fs::File,
    triangles: std::fs::File,
    counts: (usize, usize),
    normals: bool,
}

const RUN: usize = 1 << 16;

impl SpooledMesh {
    fn read_runs(
        file: &mut std::fs::File,
        record: usize,
        count: usize,
        f: &mut dyn FnMut(&[u8]) -> Result<(), MeshIoError>,
    ) -> Result<(), MeshIoError> {
        use std::io::{Read, Seek};
        file.seek(std::io::SeekFrom::Start(0))?;
        let mut r = std::io::BufReader::with_capacity(1 << 20, &*file);
        let mut buf = vec![0u8; RUN * record];
        let mut left = count;
        while left > 0 {
            let n = left.min(RUN);
            r.read_exact(&mut buf[..n * record])?;
            f(&buf[..n * record])?;
            left -= n;
        }
        Ok(())
    }
}

fn f32s(b: &[u8]) -> impl Iterator<Item = f32> + '_ {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

impl MeshSource for SpooledMesh {
    fn vertex_count(&self) -> usize {
        self.counts.0
    }
    fn triangle_count(&self) -> usize {
        self.counts.1
    }
    fn has_normals(&self) -> bool {
        self.normals
    }
    fn vertices(&mut self, f: &mut VertexRuns<'_>) -> Result<(), MeshIoError> {
        let with = self.normals;
        let record = if with { 24 } else { 12 };
        let (mut ps, mut ns) = (Vec::with_capacity(RUN), Vec::with_capacity(RUN));
        let count = self.counts.0;
        Self::read_runs(&mut self.vertices, record, count, &mut |b| {
            ps.clear();
            ns.clear();
            let mut it = f32s(b);
            while let Some(x) = it.next() {
                let p = [x, it.next().unwrap_or(0.0), it.next().unwrap_or(0.0)];
                ps.push(p);
                if with {
                    ns.push([
                        it.next().unwrap_or(0.0),
                        it.next().unwrap_or(0.0),
                        it.next().unwrap_or(0.0),
                    ]);
                }
            }
            f(&ps, &ns)
        })
    }
    fn triangles(&mut self, f: &mut TriangleRuns<'_>) -> Result<(), MeshIoError> {
        let mut ts: Vec<[u32; 3]> = Vec::with_capacity(RUN);
        let (vertices, count) = self.counts;
        let mut done = 0usize;
        Self::read_runs(&mut self.triangles, 12, count, &mut |b| {
            ts.clear();
            for c in b.chunks_exact(12) {
                let t: [u32; 3] = std::array::from_fn(|k| {
                    u32::from_le_bytes([c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3]])
                });
                if let Some(&index) = t.iter().find(|&&i| i as usize >= vertices) {
                    return Err(MeshIoError::IndexOutOfRange {
                        triangle: done + ts.len(),
                        index: index.into(),
                        vertices,
                    });
                }
                ts.push(t);
            }
            done += ts.len();
            f(&ts)
        })
    }
}

impl SpooledMesh {
    /// Every triangle, read back into memory (12 bytes a triangle).
    pub fn all_triangles(&mut self) -> Result<Vec<[u32; 3]>, MeshIoError> {
        let mut all = Vec::with_capacity(self.counts.1);
        self.triangles(&mut |ts| {
            all.extend_from_slice(ts);
            Ok(())
        })?;
        Ok(all)
    }
}

/// Writes the mesh `src` gives in `format` (its counts checked against the format; its indices
/// checked by the source).
pub fn write_source(
    src: &mut dyn MeshSource,
    format: MeshFormat,
    w: &mut impl Write,
) -> Result<(), MeshIoError> {
    check_counts(format, src.vertex_count(), src.triangle_count())?;
    match format {
        MeshFormat::PlyBinary => ply::write(src, false, w),
        MeshFormat::PlyAscii => ply::write(src, true, w),
        MeshFormat::Obj => obj::write(src, w),
        MeshFormat::Vtk => vtk::write(src, false, w),
        MeshFormat::Stl => stl::write(src, false, w),
        MeshFormat::StlAscii => stl::write(src, true, w),
    }
}

/// Reads a mesh in `format` from `r`. PLY and STL are read in whichever encoding the input has
/// (the variant named only picks the family), VTK in ASCII or binary. Normals are those of the
/// file where it has vertex normals (PLY `nx ny nz`, OBJ `vn`, VTK point-data `NORMALS`), none
/// otherwise.
pub fn read_mesh(r: &mut impl BufRead, format: MeshFormat) -> Result<Mesh, MeshIoError> {
    let mesh = match format {
        MeshFormat::PlyBinary | MeshFormat::PlyAscii => ply::read(r)?,
        MeshFormat::Obj => obj::read(r)?,
        MeshFormat::Vtk => vtk::read(r)?,
        MeshFormat::Stl | MeshFormat::StlAscii => stl::read(r)?,
    };
    check_indices(&mesh)?;
    Ok(mesh)
}

/// What [`write_mesh`] checks before writing a byte.
fn check(mesh: &Mesh, format: MeshFormat) -> Result<(), MeshIoError> {
    if !mesh.normals.is_empty() && mesh.normals.len() != mesh.positions.len() {
        return Err(MeshIoError::NormalCount {
            normals: mesh.normals.len(),
            positions: mesh.positions.len(),
        });
    }
    check_counts(format, mesh.positions.len(), mesh.triangles.len())?;
    check_indices(mesh)
}

fn check_indices(mesh: &Mesh) -> Result<(), MeshIoError> {
    let vertices = mesh.positions.len();
    for (triangle, t) in mesh.triangles.iter().enumerate() {
        if let Some(&index) = t.iter().find(|&&i| i as usize >= vertices) {
            return Err(MeshIoError::IndexOutOfRange {
                triangle,
                index: index.into(),
                vertices,
            });
        }
    }
    Ok(())
}

/// The counts each format can hold: PLY writes `int` indices, legacy VTK an `int` point count
/// and an `int` connectivity size (4 per triangle), binary STL a `u32` triangle count. OBJ and ASCII STL
/// have no limit beyond the mesh's own `u32` indices.
fn check_counts(format: MeshFormat, vertices: usize, triangles: usize) -> Result<(), MeshIoError> {
    const INT: usize = i32::MAX as usize;
    let too_large = |reason: String| Err(MeshIoError::TooLarge { format, reason });
    match format {
        MeshFormat::PlyBinary | MeshFormat::PlyAscii if vertices > INT + 1 => too_large(format!(
            "{vertices} vertices, but its int indices reach {} vertices",
            INT + 1
        )),
        MeshFormat::Vtk if vertices > INT => too_large(format!(
            "{vertices} vertices, but its int point count reaches {INT}"
        )),
        MeshFormat::Vtk if triangles > INT / 4 => too_large(format!(
            "{triangles} triangles, but its int connectivity size (4 per triangle) reaches {} \
             triangles",
            INT / 4
        )),
        MeshFormat::Stl if triangles > u32::MAX as usize => too_large(format!(
            "{triangles} triangles, but its u32 count reaches {}",
            u32::MAX
        )),
        _ => Ok(()),
    }
}

/// The unit right-hand normal of a triangle (zero when it is degenerate), computed in f64.
fn facet_normal(p: [[f32; 3]; 3]) -> [f32; 3] {
    let [a, b, c] = p.map(|v| v.map(f64::from));
    let n = cross(sub(b, a), sub(c, a));
    let len = norm(n);
    if len > 0.0 && len.is_finite() {
        n.map(|c| (c / len) as f32)
    } else {
        [0.0; 3]
    }
}

/// Splits a polygon into a fan of triangles around its first corner (a triangle stays itself).
fn fan(poly: &[u32], out: &mut Vec<[u32; 3]>) {
    for k in 1..poly.len().saturating_sub(1) {
        out.push([poly[0], poly[k], poly[k + 1]]);
    }
}

/// A vertex index read as a number (any PLY or VTK type): a whole number in `u32` range.
fn to_index(v: f64) -> Option<u32> {
    (v >= 0.0 && v <= f64::from(u32::MAX) && v.fract() == 0.0).then_some(v as u32)
}

/// Elements reserved ahead of the data: a count read from a header never sizes an allocation by
/// itself; past this, vectors grow as the data arrives.
const RESERVE: usize = 1 << 16;

fn reserve_for<T>(count: u64) -> Vec<T> {
    Vec::with_capacity(count.min(RESERVE as u64) as usize)
}

#[cfg(test)]
mod tests {

    /// A mesh spooled to files writes the same bytes, in every format, as the mesh in memory.
    #[test]
    fn spooled_meshes_write_what_meshes_in_memory_do() {
        use crate::MeshSink;
        let dir = tempfile::tempdir().unwrap();
        for normals in [true, false] {
            let mut m = Mesh::default();
            for i in 0..70_000u32 {
                let x = i as f32 * 0.25;
                m.positions.push([x, x.sin(), -x]);
                if normals {
                    m.normals.push([0.0, 1.0, 0.0]);
                }
            }
            for i in 0..69_998u32 {
                m.triangles.push([i, i + 1, i + 2]);
            }
            let prefix = dir.path().join(format!("s{normals}"));
            let mut spool = Spool::create(&prefix).unwrap();
            // In uneven runs, as batches come.
            for (a, b) in [(0, 5), (5, 40_000), (40_000, 70_000)] {
                let ns = if normals { &m.normals[a..b] } else { &[][..] };
                spool.vertices(&m.positions[a..b], ns).unwrap();
            }
            spool.triangles(&m.triangles[..3]).unwrap();
            spool.triangles(&m.triangles[3..]).unwrap();
            let mut spooled = spool.finish().unwrap();
            for format in MeshFormat::ALL {
                let (mut a, mut b) = (Vec::new(), Vec::new());
                write_mesh(&m, format, &mut a).unwrap();
                write_source(&mut spooled, format, &mut b).unwrap();
                assert!(a == b, "{format} normals {normals}");
            }
            assert_eq!(spooled.all_triangles().unwrap(), m.triangles);
            drop(spooled);
            assert!(
                !dir.path().join(format!("s{normals}.vertices")).exists(),
                "removed on drop"
            );
        }
    }
    use super::*;
    use proptest::prelude::*;

    /// A spool refuses names that exist and removes only what it made: a file already named as
    /// either of its files is kept as it was.
    #[test]
    fn a_spool_never_removes_a_file_it_did_not_make() {
        let dir = tempfile::tempdir().unwrap();
        for taken in [".vertices", ".triangles"] {
            let prefix = dir.path().join(format!("p{taken}"));
            let mut theirs = prefix.as_os_str().to_owned();
            theirs.push(taken);
            std::fs::write(&theirs, b"mine").unwrap();
            assert!(Spool::create(&prefix).is_err(), "{taken}");
            assert_eq!(std::fs::read(&theirs).unwrap(), b"mine", "{taken}");
            let mut other = prefix.as_os_str().to_owned();
            other.push(if taken == ".vertices" {
                ".triangles"
            } else {
                ".vertices"
            });
            assert!(
                !std::path::Path::new(&other).exists(),
                "{taken}: left behind"
            );
        }
    }

    /// A regular octahedron around an awkward centre (decimal fractions, a large and a tiny
    /// coordinate), with unit normals that are not round numbers either.
    fn octahedron() -> Mesh {
        let c = [0.1f32, -12345.678, 3.3e-5];
        let r = 0.7f32;
        let mut positions = Vec::new();
        for axis in 0..3 {
            for sign in [1.0, -1.0] {
                let mut p = c;
                p[axis] += sign * r;
                positions.push(p);
            }
        }
        // One face per octant, vertex 2·axis + (sign < 0); odd octants flip to stay outward.
        let mut triangles = Vec::new();
        for octant in 0..8u32 {
            let s = [octant & 1, octant >> 1 & 1, octant >> 2 & 1];
            let mut t = [s[0], 2 + s[1], 4 + s[2]];
            if (s[0] + s[1] + s[2]) % 2 == 1 {
                t.swap(1, 2);
            }
            triangles.push(t);
        }
        let normals = positions
            .iter()
            .map(|p| {
                let d = [p[0] - c[0] + 0.01, p[1] - c[1] - 0.02, p[2] - c[2] + 0.03];
                let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                d.map(|v| v / l)
            })
            .collect();
        Mesh {
            positions,
            normals,
            triangles,
        }
    }

    /// The unit cube of `mesh.rs`'s tests, without normals.
    fn cube() -> Mesh {
        let positions = (0..8)
            .map(|n| [(n & 1) as f32, (n >> 1 & 1) as f32, (n >> 2 & 1) as f32])
            .collect();
        let quads = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        let triangles = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        Mesh {
            positions,
            normals: Vec::new(),
            triangles,
        }
    }

    fn bytes_of(mesh: &Mesh, format: MeshFormat) -> Vec<u8> {
        let mut out = Vec::new();
        write_mesh(mesh, format, &mut out).unwrap();
        out
    }

    fn read(bytes: &[u8], format: MeshFormat) -> Result<Mesh, MeshIoError> {
        read_mesh(&mut &bytes[..], format)
    }

    fn bits(v: &[[f32; 3]]) -> Vec<[u32; 3]> {
        v.iter().map(|p| p.map(f32::to_bits)).collect()
    }

    /// Each triangle as its corners' positions, bit patterns (what STL keeps).
    fn corner_bits(m: &Mesh) -> Vec<[[u32; 3]; 3]> {
        m.triangles
            .iter()
            .map(|t| t.map(|i| m.positions[i as usize].map(f32::to_bits)))
            .collect()
    }

    /// `back` is `mesh` as `format` carries it: everything bit for bit, except that STL has
    /// merged vertices (compared by the triangles' corners) and no normals.
    fn assert_carried(mesh: &Mesh, back: &Mesh, format: MeshFormat) {
        if matches!(format, MeshFormat::Stl | MeshFormat::StlAscii) {
            assert_eq!(corner_bits(back), corner_bits(mesh), "{format}");
            assert!(back.normals.is_empty(), "{format}");
        } else {
            assert_eq!(bits(&back.positions), bits(&mesh.positions), "{format}");
            assert_eq!(back.triangles, mesh.triangles, "{format}");
            assert_eq!(bits(&back.normals), bits(&mesh.normals), "{format}");
        }
    }

    #[test]
    fn every_format_round_trips() {
        let mut bare = octahedron();
        bare.normals.clear();
        for format in MeshFormat::ALL {
            for mesh in [octahedron(), bare.clone(), cube(), Mesh::default()] {
                let back = read(&bytes_of(&mesh, format), format).unwrap();
                assert_carried(&mesh, &back, format);
                // Topology survives STL's merge: the octahedron and the cube stay closed.
                assert_eq!(back.topology(), mesh.topology(), "{format}");
            }
        }
    }

    #[test]
    fn ascii_vtk_round_trips() {
        for mesh in [octahedron(), cube()] {
            let mut out = Vec::new();
            vtk::write(&mut &mesh, true, &mut out).unwrap();
            assert!(out.starts_with(b"# vtk DataFile Version 3.0\nbrickvol mesh\nASCII\n"));
            assert_carried(
                &mesh,
                &read(&out, MeshFormat::Vtk).unwrap(),
                MeshFormat::Vtk,
            );
        }
    }

    #[test]
    fn either_encoding_is_read_whichever_variant_is_named() {
        let mesh = octahedron();
        for (a, b) in [
            (MeshFormat::PlyBinary, MeshFormat::PlyAscii),
            (MeshFormat::Stl, MeshFormat::StlAscii),
        ] {
            assert_carried(&mesh, &read(&bytes_of(&mesh, a), b).unwrap(), a);
            assert_carried(&mesh, &read(&bytes_of(&mesh, b), a).unwrap(), b);
        }
    }

    #[test]
    fn files_have_the_documented_layout() {
        let mesh = octahedron();
        let (n, m) = (mesh.positions.len(), mesh.triangles.len());
        let ply = bytes_of(&mesh, MeshFormat::PlyBinary);
        let header = "ply\nformat binary_little_endian 1.0\ncomment written by brickvol\n\
            element vertex 6\nproperty float x\nproperty float y\nproperty float z\n\
            property float nx\nproperty float ny\nproperty float nz\nelement face 8\n\
            property list uchar int vertex_indices\nend_header\n";
        assert!(ply.starts_with(header.as_bytes()));
        assert_eq!(ply.len(), header.len() + 24 * n + 13 * m);
        let first = &ply[header.len()..header.len() + 4];
        assert_eq!(first, mesh.positions[0][0].to_le_bytes());

        let stl = bytes_of(&mesh, MeshFormat::Stl);
        assert_eq!(stl.len(), 84 + 50 * m);
        assert!(!stl.starts_with(b"solid"));
        assert_eq!(stl[80..84], (m as u32).to_le_bytes());
        // The stored normal is the triangle's unit right-hand normal: outward (near (1, 1, 1)/√3;
        // the f32 corners at y ≈ −12345 are 0.001 apart).
        let normal = |k: usize| f32::from_le_bytes(stl[84 + 4 * k..88 + 4 * k].try_into().unwrap());
        let s = 1.0 / 3f32.sqrt();
        for (k, want) in [s, s, s].into_iter().enumerate() {
            assert!((normal(k) - want).abs() < 1e-2, "{}", normal(k));
        }
        let length = (0..3).map(|k| normal(k) * normal(k)).sum::<f32>().sqrt();
        assert!((length - 1.0).abs() < 1e-6);

        let vtk = bytes_of(&mesh, MeshFormat::Vtk);
        let header = format!(
            "# vtk DataFile Version 3.0\nbrickvol mesh\nBINARY\nDATASET POLYDATA\nPOINTS {n} float\n"
        );
        assert!(vtk.starts_with(header.as_bytes()));
        let x = &vtk[header.len()..header.len() + 4];
        assert_eq!(x, mesh.positions[0][0].to_be_bytes(), "big-endian");
        let polygons = format!("\nPOLYGONS {m} {}\n", 4 * m);
        let at = header.len() + 12 * n;
        assert_eq!(&vtk[at..at + polygons.len()], polygons.as_bytes());
        let normals = format!("\nPOINT_DATA {n}\nNORMALS Normals float\n");
        let at = at + polygons.len() + 16 * m;
        assert_eq!(&vtk[at..at + normals.len()], normals.as_bytes());
        assert_eq!(vtk.len(), at + normals.len() + 12 * n + 1);

        let obj = String::from_utf8(bytes_of(&mesh, MeshFormat::Obj)).unwrap();
        assert!(obj.contains("\nv 0.8 -12345.678 0.000033\n"), "{obj}");
        assert!(obj.contains("\nf 1//1 3//3 5//5\n"), "{obj}");
        let obj = String::from_utf8(bytes_of(&cube(), MeshFormat::Obj)).unwrap();
        assert!(obj.contains("\nf 1 3 4\n") && !obj.contains("vn"), "{obj}");

        let stl = String::from_utf8(bytes_of(&cube(), MeshFormat::StlAscii)).unwrap();
        assert!(stl.starts_with("solid brickvol\nfacet normal 0 0 -1\nouter loop\nvertex 0 0 0\n"));
        assert!(stl.ends_with("endloop\nendfacet\nendsolid brickvol\n"));
    }

    #[test]
    fn formats_come_from_extensions() {
        let f = |name: &str, ascii| MeshFormat::from_path(Path::new(name), ascii);
        assert_eq!(f("a/b.ply", false).unwrap(), MeshFormat::PlyBinary);
        assert_eq!(f("b.PLY", true).unwrap(), MeshFormat::PlyAscii);
        assert_eq!(f("b.Obj", false).unwrap(), MeshFormat::Obj);
        assert_eq!(f("b.obj", true).unwrap(), MeshFormat::Obj);
        assert_eq!(f("b.vtk", true).unwrap(), MeshFormat::Vtk);
        assert_eq!(f("b.stl", false).unwrap(), MeshFormat::Stl);
        assert_eq!(f("b.sTl", true).unwrap(), MeshFormat::StlAscii);
        for format in MeshFormat::ALL {
            let name = format!("mesh.{}", format.extension());
            let ascii = format.name().starts_with("ASCII");
            assert_eq!(f(&name, ascii).unwrap(), format);
        }
        let e = f("surface.off", false).unwrap_err().to_string();
        assert!(
            e.contains("surface.off")
                && e.contains("\"off\"")
                && e.contains(".ply, .obj, .vtk or .stl"),
            "{e}"
        );
        let e = f("surface", false).unwrap_err().to_string();
        assert!(e.contains("\"\""), "{e}");
    }

    #[test]
    fn writing_checks_the_mesh_first() {
        let mut mesh = cube();
        mesh.triangles[5][1] = 8;
        for format in MeshFormat::ALL {
            let mut out = Vec::new();
            let e = write_mesh(&mesh, format, &mut out).unwrap_err();
            assert!(matches!(
                e,
                MeshIoError::IndexOutOfRange {
                    triangle: 5,
                    index: 8,
                    vertices: 8
                }
            ));
            assert!(out.is_empty(), "nothing is written");
        }
        let mut mesh = cube();
        mesh.normals = vec![[0.0; 3]; 7];
        let e = write_mesh(&mesh, MeshFormat::Obj, &mut Vec::new()).unwrap_err();
        assert!(matches!(
            e,
            MeshIoError::NormalCount {
                normals: 7,
                positions: 8
            }
        ));

        // The limits, without building meshes of billions of vertices.
        let big = 1usize << 31;
        for format in [MeshFormat::PlyBinary, MeshFormat::PlyAscii] {
            assert!(check_counts(format, big, 0).is_ok());
            let e = check_counts(format, big + 1, 0).unwrap_err().to_string();
            assert!(
                e.contains("2147483649 vertices") && e.contains(format.name()),
                "{e}"
            );
        }
        assert!(check_counts(MeshFormat::Vtk, big - 1, 0).is_ok());
        let e = check_counts(MeshFormat::Vtk, big, 0)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("legacy VTK cannot hold this mesh: 2147483648 vertices"),
            "{e}"
        );
        assert!(check_counts(MeshFormat::Vtk, 3, (1 << 29) - 1).is_ok());
        assert!(check_counts(MeshFormat::Vtk, 3, 1 << 29).is_err());
        assert!(check_counts(MeshFormat::Stl, 3, u32::MAX as usize).is_ok());
        assert!(check_counts(MeshFormat::Stl, 3, u32::MAX as usize + 1).is_err());
        assert!(check_counts(MeshFormat::StlAscii, 3, u32::MAX as usize + 1).is_ok());
        assert!(check_counts(MeshFormat::Obj, 1 << 32, u32::MAX as usize + 1).is_ok());
    }

    #[test]
    fn facet_normals_are_unit_or_zero() {
        let n = facet_normal([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 3.0, 0.0]]);
        assert_eq!(n, [0.0, 0.0, 1.0]);
        assert_eq!(facet_normal([[1.0; 3], [1.0; 3], [2.0; 3]]), [0.0; 3]);
        assert_eq!(
            facet_normal([[0.0; 3], [f32::MAX, 0.0, 0.0], [0.0, f32::MAX, 0.0]]),
            [0.0, 0.0, 1.0]
        );
    }

    /// A square of two triangles at z = 0, as the foreign samples below describe it.
    fn square() -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        (
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        )
    }

    #[test]
    fn foreign_ply_is_read() {
        // ASCII, extra properties and elements, a quad, double normals, vertex_index.
        let text = "ply\r\nformat ascii 1.0\r\ncomment from elsewhere\r\nobj_info x\r\n\
            element vertex 4\r\nproperty double nx\r\nproperty float x\r\nproperty uchar red\r\n\
            property float y\r\nproperty float z\r\nproperty list uchar float tags\r\n\
            property double ny\r\nproperty double nz\r\n\
            element face 1\r\nproperty uchar flags\r\nproperty list uint8 uint32 vertex_index\r\n\
            element edge 1\r\nproperty int vertex1\r\nproperty int vertex2\r\nend_header\r\n\
            0 0 7 0 0 0 0 1\r\n0 1 7 0 0 2 1 2 0 1\r\n0 1 7 1 0 0 0 1\r\n0 0 7 1 0 0 0 1\r\n\
            9 4 0 1 2 3\r\n0 1\r\n";
        let m = read(text.as_bytes(), MeshFormat::PlyBinary).unwrap();
        assert_eq!((m.positions.clone(), m.triangles.clone()), square());
        assert_eq!(m.normals, vec![[0.0, 0.0, 1.0]; 4]);

        // Big-endian binary: double positions, int8 count, uint indices, no normals.
        let mut b = b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty double x\n\
            property double y\nproperty double z\nelement face 1\n\
            property list char uint vertex_indices\nend_header\n"
            .to_vec();
        for p in square().0 {
            for c in p {
                b.extend_from_slice(&f64::from(c).to_be_bytes());
            }
        }
        b.push(4);
        for i in 0..4u32 {
            b.extend_from_slice(&i.to_be_bytes());
        }
        let m = read(&b, MeshFormat::PlyAscii).unwrap();
        assert_eq!((m.positions, m.triangles), square());
        assert!(m.normals.is_empty());
    }

    #[test]
    fn foreign_obj_is_read() {
        let text = "# exported\nmtllib a.mtl\no square\nv 0 0 0\nv 1 0 0 1.0\nv 1 1 0\nv 0 1 0 \
            0.5 0.5 0.5\nvt 0 0\nvt 1 1\nvn 0 0 1\nvn 0 0 -1\ng g1\nusemtl m\ns off\n\
            f 1/1/1 2/2/1 -2/1/-1 \\\n  -1/2/1\nl 1 2\n";
        let m = read(text.as_bytes(), MeshFormat::Obj).unwrap();
        assert_eq!((m.positions.clone(), m.triangles.clone()), square());
        // Each vertex takes its first corner's normal.
        assert_eq!(
            m.normals,
            vec![
                [0.0, 0.0, 1.0],
                [0.0, 0.0, 1.0],
                [0.0, 0.0, -1.0],
                [0.0, 0.0, 1.0]
            ]
        );
        // Without normals on every corner, there are none.
        let text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2 3\nf 1/1 3/2 4/3\n";
        let m = read(text.as_bytes(), MeshFormat::Obj).unwrap();
        assert_eq!((m.positions, m.triangles), square());
        assert!(m.normals.is_empty());
    }

    #[test]
    fn foreign_vtk_is_read() {
        // 5.1 cells, strips, lines, attribute sections to skip, METADATA blocks.
        let text = "# vtk DataFile Version 5.1\nfrom elsewhere\nASCII\n\n\
            DATASET POLYDATA\nFIELD FieldData 1\nTIME 1 1 double\n2.5\n\
            POINTS 4 double\n0 0 0 1 0 0\n1 1 0 0 1 0\nMETADATA\nINFORMATION 0\n\n\
            LINES 2 2\nOFFSETS vtktypeint64\n0 2\nCONNECTIVITY vtktypeint64\n0 1\n\
            POLYGONS 2 4\nOFFSETS vtktypeint64\n0 4\nCONNECTIVITY vtktypeint64\n0 1 2 3\n\
            POINT_DATA 4\nSCALARS s float 2\nLOOKUP_TABLE default\n1 2 3 4 5 6 7 8\n\
            VECTORS v float\n0 0 0 0 0 0 0 0 0 0 0 0\nNORMALS n double\n0 0 1 0 0 1 0 0 1 0 0 1\n\
            CELL_DATA 2\nNORMALS cn float\n1 0 0 1 0 0\nFIELD f 3\nids 1 2 int\n7 8\n\
            METADATA\nINFORMATION 1\nNAME L2_NORM_RANGE LOCATION vtkDataArray\nDATA 2 7 8\n\n\
            NULL_ARRAY\nmore 2 1 float\n0.5 1.5\nMETADATA\nINFORMATION 0\n\n";
        let m = read(text.as_bytes(), MeshFormat::Vtk).unwrap();
        assert_eq!((m.positions, m.triangles), square());
        assert_eq!(m.normals, vec![[0.0, 0.0, 1.0]; 4]);

        // 3.0 binary with a triangle strip and a vertex cell.
        let mut b =
            b"# vtk DataFile Version 3.0\nstrip\nBINARY\nDATASET POLYDATA\nPOINTS 4 float\n"
                .to_vec();
        let strip = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
        ];
        for c in strip.as_flattened() {
            b.extend_from_slice(&f32::to_be_bytes(*c));
        }
        b.extend_from_slice(b"\nVERTICES 1 2\n");
        for v in [1i32, 3] {
            b.extend_from_slice(&v.to_be_bytes());
        }
        b.extend_from_slice(b"\nTRIANGLE_STRIPS 1 5\n");
        for v in [4i32, 0, 1, 2, 3] {
            b.extend_from_slice(&v.to_be_bytes());
        }
        b.extend_from_slice(b"\n");
        let m = read(&b, MeshFormat::Vtk).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2], [2, 1, 3]]);
        assert!(m.topology().misoriented_edges == 0);
    }

    #[test]
    fn foreign_stl_is_read() {
        let text = "solid  part one \n  facet normal 0 0 1\n    outer loop\n      vertex 0 0 0\n\
            vertex 1 0 0\n vertex 1 1 0\n endloop\n endfacet\nendsolid part one\n\
            SOLID two\nFACET NORMAL 0 0 0\nOUTER LOOP\nVERTEX 0 0 0\nVERTEX 1 1 0\nVERTEX 0 1 0\n\
            ENDLOOP\nENDFACET\nENDSOLID\n";
        let m = read(text.as_bytes(), MeshFormat::Stl).unwrap();
        assert_eq!((m.positions, m.triangles), square());

        // A name that is not ASCII.
        let text = "solid Überteil\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n\
            vertex 1 1 0\nendloop\nendfacet\nendsolid Überteil\n";
        assert_eq!(
            read(text.as_bytes(), MeshFormat::Stl).unwrap().triangles,
            vec![[0, 1, 2]]
        );

        // A binary file whose header starts with "solid", with −0 and 0 to merge.
        let mut b = [b' '; 80].to_vec();
        b[..11].copy_from_slice(b"solid fake ");
        b.extend_from_slice(&2u32.to_le_bytes());
        for tri in [
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]],
            [[-0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, -0.0]],
        ] {
            b.extend_from_slice(&[0; 12]);
            for c in tri.as_flattened() {
                b.extend_from_slice(&f32::to_le_bytes(*c));
            }
            b.extend_from_slice(&[0; 2]);
        }
        let m = read(&b, MeshFormat::StlAscii).unwrap();
        assert_eq!((m.positions, m.triangles), square());
    }

    /// What reading `input` as `format` must give: an error of the kind `kind` names, whose
    /// message contains `says`.
    fn assert_fails(format: MeshFormat, input: &[u8], kind: &str, says: &str) {
        let e = read(input, format).expect_err(&String::from_utf8_lossy(input));
        let got = match e {
            MeshIoError::Malformed { .. } => "malformed",
            MeshIoError::Truncated { .. } => "truncated",
            MeshIoError::IndexOutOfRange { .. } => "index",
            _ => "other",
        };
        assert_eq!(got, kind, "{e}");
        assert!(e.to_string().contains(says), "{e}");
    }

    #[test]
    fn malformed_input_is_an_error() {
        use MeshFormat::*;
        let ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
            property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
            0 0 0\n1 0 0\n0 1 0\n";
        assert_fails(PlyBinary, b"", "malformed", "not a PLY file");
        assert_fails(
            PlyBinary,
            b"ply\nformat ascii 1.0\n",
            "truncated",
            "end_header",
        );
        assert_fails(
            PlyBinary,
            b"ply\nformat ascii 1.0\nelement v 1\nproperty half x\nend_header\n",
            "malformed",
            "line 4: unknown property type \"half\"",
        );
        assert_fails(
            PlyBinary,
            b"ply\nformat utf8 1.0\nend_header\n",
            "malformed",
            "unknown encoding",
        );
        assert_fails(
            PlyBinary,
            b"ply\nelement vertex 1\nend_header\n",
            "malformed",
            "no format",
        );
        assert_fails(
            PlyBinary,
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n",
            "malformed",
            "no x, y and z",
        );
        assert_fails(
            PlyAscii,
            format!("{ply}3 0 1 3\n").as_bytes(),
            "index",
            "triangle 0 uses vertex 3",
        );
        assert_fails(
            PlyAscii,
            format!("{ply}2 0 1\n").as_bytes(),
            "malformed",
            "face 0 has 2 vertices",
        );
        assert_fails(
            PlyAscii,
            format!("{ply}3 0 1 -1\n").as_bytes(),
            "malformed",
            "-1 is not a vertex index",
        );
        assert_fails(
            PlyAscii,
            format!("{ply}3 0 1\n").as_bytes(),
            "truncated",
            "face element",
        );
        let bad = ply.replace("0 1 0", "0 one 0");
        assert_fails(
            PlyAscii,
            bad.as_bytes(),
            "malformed",
            "line 12: the vertex element: \"one\"",
        );
        // A count of 10^18 vertices with no data behind it: no allocation, an error.
        let huge = "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000000000\n\
            property float x\nproperty float y\nproperty float z\nend_header\n\x01\x02";
        assert_fails(
            PlyBinary,
            huge.as_bytes(),
            "truncated",
            "byte 135, in the vertex element",
        );
        let mut binary = bytes_of(&octahedron(), PlyBinary);
        binary.pop();
        assert_fails(PlyBinary, &binary, "truncated", "face element");

        assert_fails(
            Obj,
            b"v 0 0 0\nf 1 2 3\n",
            "malformed",
            "line 2: vertex index \"2\" out of range",
        );
        assert_fails(
            Obj,
            b"v 0 0 0\nf 0 1 1\n",
            "malformed",
            "vertex index \"0\"",
        );
        assert_fails(
            Obj,
            b"v 0 0 0\nf -2 1 1\n",
            "malformed",
            "vertex index \"-2\"",
        );
        assert_fails(
            Obj,
            b"v 0 0 0\nvn 0 0 1\nf 1//2 1//1 1//1\n",
            "malformed",
            "normal index \"2\"",
        );
        assert_fails(
            Obj,
            b"v 0 0 0\nf 1/1/1/1 1 1\n",
            "malformed",
            "bad face corner",
        );
        assert_fails(
            Obj,
            b"v 0 0\n",
            "malformed",
            "v: expected a number, found \"\"",
        );
        assert_fails(
            Obj,
            b"v 0 0 0\nv 1 0 0\nf 1 2\n",
            "malformed",
            "needs at least 3",
        );

        let vtk = "# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0 0 1 0\n";
        assert_fails(
            Vtk,
            b"# vtk DataFile\n",
            "malformed",
            "not a legacy VTK file",
        );
        assert_fails(
            Vtk,
            b"# vtk DataFile Version 3.0\nt\nTEXT\n",
            "malformed",
            "neither ASCII nor BINARY",
        );
        assert_fails(
            Vtk,
            b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET STRUCTURED_POINTS\n",
            "malformed",
            "only POLYDATA",
        );
        assert_fails(
            Vtk,
            b"# vtk DataFile Version 3.0\nt\nASCII\nPOINTS 0 float\n",
            "malformed",
            "expected DATASET",
        );
        assert_fails(
            Vtk,
            b"# vtk DataFile Version 3.0\nt\nASCII\n",
            "truncated",
            "DATASET",
        );
        assert_fails(
            Vtk,
            format!("{vtk}POLYGONS 1 4\n3 0 1 3\n").as_bytes(),
            "index",
            "uses vertex 3",
        );
        assert_fails(
            Vtk,
            format!("{vtk}POLYGONS 1 5\n3 0 1 2\n").as_bytes(),
            "malformed",
            "fill 4 of the 5",
        );
        assert_fails(
            Vtk,
            format!("{vtk}POLYGONS 2 4\n3 0 1 2\n").as_bytes(),
            "malformed",
            "do not fit",
        );
        assert_fails(
            Vtk,
            format!("{vtk}POLYGONS 1 4\n4 0 1 2\n").as_bytes(),
            "malformed",
            "more than the 3 values",
        );
        assert_fails(
            Vtk,
            format!("{vtk}POLYGONS 1 3\n2 0 1\n").as_bytes(),
            "malformed",
            "needs at least 3",
        );
        assert_fails(
            Vtk,
            format!("{vtk}POINT_DATA 2\n").as_bytes(),
            "malformed",
            "POINT_DATA 2 for 3 points",
        );
        assert_fails(
            Vtk,
            format!("{vtk}NORMALS n float\n").as_bytes(),
            "malformed",
            "before POINT_DATA",
        );
        assert_fails(
            Vtk,
            format!("{vtk}CELLS 1 1\n").as_bytes(),
            "malformed",
            "unsupported section",
        );
        assert_fails(
            Vtk,
            format!("{vtk}POINT_DATA 3\nNORMALS n half\n").as_bytes(),
            "malformed",
            "unknown data type",
        );
        let v5 = vtk.replace("3.0", "5.1");
        assert_fails(
            Vtk,
            format!("{v5}POLYGONS 2 3\nOFFSETS int\n0 4\n").as_bytes(),
            "malformed",
            "offset 4 is not in order",
        );
        assert_fails(
            Vtk,
            format!("{v5}POLYGONS 2 3\nCONNECTIVITY int\n").as_bytes(),
            "malformed",
            "expected OFFSETS",
        );
        let huge = "# vtk DataFile Version 3.0\nt\nBINARY\nDATASET POLYDATA\nPOINTS 1000000000000000 float\n\0\0";
        assert_fails(Vtk, huge.as_bytes(), "truncated", "POINTS");
        let mut binary = bytes_of(&octahedron(), Vtk);
        binary.truncate(binary.len() - 2);
        assert_fails(Vtk, &binary, "truncated", "NORMALS");

        assert_fails(
            Stl,
            b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\n",
            "truncated",
            "vertices",
        );
        assert_fails(
            Stl,
            b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nendloop\nendfacet\nendsolid\n",
            "malformed",
            "a facet of 1 vertices",
        );
        assert_fails(Stl, b"solid x\nfacet normal 0 0 1\n", "truncated", "outer");
        assert_fails(
            Stl,
            b"solid x\nfacet normal 0 0 up\n",
            "malformed",
            "line 2: expected a number for the facet normal, found \"up\"",
        );
        assert_fails(
            Stl,
            b"solid x\nendsolid x\nfacet\n",
            "malformed",
            "expected solid",
        );
        assert_fails(Stl, b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\n vertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\n", "truncated", "no endsolid");
        assert_fails(Stl, &[0; 83], "truncated", "byte 83, in the triangle count");
        let mut huge = vec![0; 80];
        huge.extend_from_slice(&u32::MAX.to_le_bytes());
        assert_fails(Stl, &huge, "truncated", "facets");
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 300, failure_persistence: None, rng_seed: proptest::test_runner::RngSeed::Fixed(17), ..ProptestConfig::default() })]

        /// Random bytes, and random headers for each format followed by random bytes, give
        /// results or errors, never panics.
        #[test]
        fn readers_survive_random_bytes(
            head in 0usize..5,
            tail in proptest::collection::vec(any::<u8>(), 0..300),
        ) {
            let heads: [&[u8]; 5] = [
                b"",
                b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n",
                b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n",
                b"# vtk DataFile Version 3.0\nx\nBINARY\nDATASET POLYDATA\nPOINTS 3 float\n",
                b"solid x\nfacet normal ",
            ];
            let input = [heads[head], &tail].concat();
            for format in MeshFormat::ALL {
                let _ = read(&input, format);
            }
        }

        /// A written file, truncated and with one byte changed, gives a result or an error,
        /// never a panic; the binary formats with counts in their headers fail on any
        /// truncation.
        #[test]
        fn readers_survive_damaged_files(
            format in proptest::sample::select(MeshFormat::ALL.to_vec()),
            cut in 0.0f64..1.0,
            flip in any::<(usize, u8)>(),
        ) {
            let full = bytes_of(&octahedron(), format);
            let mut bytes = full[..(cut * full.len() as f64) as usize].to_vec();
            let truncated = read(&bytes, format);
            if matches!(format, MeshFormat::PlyBinary | MeshFormat::Stl) {
                prop_assert!(truncated.is_err());
            }
            if !bytes.is_empty() {
                let at = flip.0 % bytes.len();
                bytes[at] ^= flip.1;
            }
            let _ = read(&bytes, format);
            let mut whole = full.clone();
            let at = flip.0 % whole.len();
            whole[at] ^= flip.1;
            let _ = read(&whole, format);
        }

        /// Any finite positions and any triangles over them come back as the format carries
        /// them.
        #[test]
        fn random_meshes_round_trip(
            (positions, triangles) in proptest::collection::vec(proptest::array::uniform3(finite()), 1..20)
                .prop_flat_map(|p| {
                    let n = p.len() as u32;
                    (Just(p), proptest::collection::vec(proptest::array::uniform3(0..n), 0..30))
                }),
            with_normals in any::<bool>(),
        ) {
            let normals = if with_normals { positions.iter().map(|p| p.map(|c| c * 0.5)).collect() } else { Vec::new() };
            let mesh = Mesh { positions, normals, triangles };
            for format in MeshFormat::ALL {
                let back = read(&bytes_of(&mesh, format), format).unwrap();
                if matches!(format, MeshFormat::Stl | MeshFormat::StlAscii) {
                    // −0 and 0 merge; compare the corners as numbers.
                    let corners = |m: &Mesh| m.triangles.iter().map(|t| t.map(|i| m.positions[i as usize])).collect::<Vec<_>>();
                    prop_assert_eq!(corners(&back), corners(&mesh));
                } else {
                    assert_carried(&mesh, &back, format);
                }
            }
        }
    }

    fn finite() -> impl Strategy<Value = f32> {
        use proptest::num::f32::{NEGATIVE, NORMAL, POSITIVE, SUBNORMAL, ZERO};
        POSITIVE | NEGATIVE | NORMAL | SUBNORMAL | ZERO
    }

    /// How long writing a 4 M-triangle mesh takes in each format (into memory, so only the
    /// formatting is timed). `cargo test -p brickvol-iso --release -- --ignored --nocapture
    /// write_speed`.
    #[test]
    #[ignore]
    fn write_speed() {
        let side = 1415u32; // a grid of side² vertices, 2 (side − 1)² ≈ 4 M triangles
        let positions = (0..side * side)
            .map(|i| [(i % side) as f32 * 0.1, (i / side) as f32 * 0.1, 0.25])
            .collect();
        let normals = vec![[0.0, 0.0, 1.0]; (side * side) as usize];
        let triangles = (0..(side - 1) * (side - 1))
            .flat_map(|q| {
                let i = q / (side - 1) * side + q % (side - 1);
                [[i, i + 1, i + side + 1], [i, i + side + 1, i + side]]
            })
            .collect();
        let mesh = Mesh {
            positions,
            normals,
            triangles,
        };
        for format in MeshFormat::ALL {
            let t = std::time::Instant::now();
            let bytes = bytes_of(&mesh, format);
            let written = t.elapsed();
            let t = std::time::Instant::now();
            let back = read(&bytes, format).unwrap();
            println!(
                "{format}: {} triangles, {} MB, write {written:.2?}, read {:.2?}",
                mesh.triangles.len(),
                bytes.len() / 1_000_000,
                t.elapsed()
            );
            assert_eq!(back.triangles.len(), mesh.triangles.len());
        }
    }
}
