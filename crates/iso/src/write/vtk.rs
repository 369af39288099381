//! Legacy VTK POLYDATA: version 3.0 out (POINTS, POLYGONS, point-data NORMALS; binary is
//! big-endian, as the legacy format requires); ASCII or binary in, 3.0 cells or the 5.x
//! OFFSETS/CONNECTIVITY ones, with vertices, lines and attribute sections skipped.

use std::io::{BufRead, BufWriter, Write};

use super::input::{Input, Number};
use super::{MeshIoError, MeshSource, fan, reserve_for, to_index};
use crate::mesh::Mesh;

/// Writes `mesh` (checked by `write_mesh`), binary unless `ascii`.
pub(super) fn write(
    src: &mut dyn MeshSource,
    ascii: bool,
    w: &mut impl Write,
) -> Result<(), MeshIoError> {
    let mut o = BufWriter::with_capacity(1 << 16, w);
    let (n, m) = (src.vertex_count(), src.triangle_count());
    let encoding = if ascii { "ASCII" } else { "BINARY" };
    write!(
        o,
        "# vtk DataFile Version 3.0\nbrickvol mesh\n{encoding}\nDATASET POLYDATA\nPOINTS {n} float\n"
    )?;
    src.positions(&mut |ps| vectors(&mut o, ps, ascii))?;
    end_vectors(&mut o, ascii)?;
    // The connectivity size fits an int: `check_counts` allows at most i32::MAX / 4 triangles.
    writeln!(o, "POLYGONS {m} {}", 4 * m)?;
    let mut cell = [0u8; 16];
    cell[..4].copy_from_slice(&3i32.to_be_bytes());
    src.triangles(&mut |ts| {
        for t in ts {
            if ascii {
                writeln!(o, "3 {} {} {}", t[0], t[1], t[2])?;
            } else {
                for (k, i) in t.iter().enumerate() {
                    cell[4 + 4 * k..8 + 4 * k].copy_from_slice(&i.to_be_bytes());
                }
                o.write_all(&cell)?;
            }
        }
        Ok(())
    })?;
    if !ascii {
        o.write_all(b"\n")?;
    }
    if src.has_normals() {
        write!(o, "POINT_DATA {n}\nNORMALS Normals float\n")?;
        src.normals(&mut |ns| vectors(&mut o, ns, ascii))?;
        end_vectors(&mut o, ascii)?;
    }
    o.flush()?;
    Ok(())
}

fn vectors(o: &mut impl Write, v: &[[f32; 3]], ascii: bool) -> Result<(), MeshIoError> {
    if ascii {
        for p in v {
            writeln!(o, "{} {} {}", p[0], p[1], p[2])?;
        }
    } else {
        let mut record = [0u8; 12];
        for p in v {
            for (k, c) in p.iter().enumerate() {
                record[4 * k..4 * k + 4].copy_from_slice(&c.to_be_bytes());
            }
            o.write_all(&record)?;
        }
    }
    Ok(())
}

/// Binary data ends with a newline before the next keyword, as VTK's own writer does.
fn end_vectors(o: &mut impl Write, ascii: bool) -> Result<(), MeshIoError> {
    if !ascii {
        o.write_all(b"\n")?;
    }
    Ok(())
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Type {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Type {
    fn parse(name: &str) -> Option<Type> {
        Some(match name.to_ascii_lowercase().as_str() {
            "char" | "signed_char" | "vtktypeint8" => Type::I8,
            "unsigned_char" | "vtktypeuint8" => Type::U8,
            "short" | "vtktypeint16" => Type::I16,
            "unsigned_short" | "vtktypeuint16" => Type::U16,
            "int" | "vtktypeint32" => Type::I32,
            "unsigned_int" | "vtktypeuint32" => Type::U32,
            // VTK writes `long` with the writer's sizeof(long): 8 on the LP64 systems that
            // write nearly all binary files.
            "long" | "vtktypeint64" | "vtkidtype" => Type::I64,
            "unsigned_long" | "vtktypeuint64" => Type::U64,
            "float" | "vtktypefloat32" => Type::F32,
            "double" | "vtktypefloat64" => Type::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Type::I8 | Type::U8 => 1,
            Type::I16 | Type::U16 => 2,
            Type::I32 | Type::U32 | Type::F32 => 4,
            Type::I64 | Type::U64 | Type::F64 => 8,
        }
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Cells {
    Vertices,
    Lines,
    Polygons,
    Strips,
}

struct Reader<'i, 'r, R: BufRead> {
    input: &'i mut Input<'r, R>,
    binary: bool,
    /// The file's major version: 5 and later write cells as OFFSETS and CONNECTIVITY.
    version: u32,
    line: Vec<u8>,
}

impl<R: BufRead> Reader<'_, '_, R> {
    /// The next non-blank line, split into words; `None` at the end of input.
    fn keyword_line(&mut self) -> Result<Option<Vec<String>>, MeshIoError> {
        while self.input.line(&mut self.line)? {
            let words: Vec<String> = String::from_utf8_lossy(&self.line)
                .split_ascii_whitespace()
                .map(str::to_owned)
                .collect();
            if !words.is_empty() {
                return Ok(Some(words));
            }
        }
        Ok(None)
    }

    fn expect_line(&mut self, keyword: &str) -> Result<Vec<String>, MeshIoError> {
        match self.keyword_line()? {
            Some(words) if words[0].eq_ignore_ascii_case(keyword) => Ok(words),
            Some(words) => Err(self
                .input
                .malformed(format!("expected {keyword}, found {:?}", words[0]))),
            None => Err(self.input.truncated(keyword)),
        }
    }

    fn count(&self, word: Option<&String>, what: &str) -> Result<u64, MeshIoError> {
        word.and_then(|w| w.parse().ok())
            .ok_or_else(|| self.input.malformed(format!("{what}: expected a count")))
    }

    fn ty(&self, word: Option<&String>, what: &str) -> Result<Type, MeshIoError> {
        let word = word.map_or("", String::as_str);
        Type::parse(word).ok_or_else(|| {
            self.input
                .malformed(format!("{what}: unknown data type {word:?}"))
        })
    }

    /// One value of type `t` (an f32 is parsed as one in ASCII, so it comes back bit for bit).
    fn value(&mut self, t: Type, what: &str) -> Result<f64, MeshIoError> {
        if !self.binary {
            let kind = match t {
                Type::F32 => Number::F32,
                Type::F64 => Number::F64,
                _ => Number::Int,
            };
            return self.input.number(kind, &t, what);
        }
        let mut b = [0u8; 8];
        self.input.read_exact(&mut b[..t.size()], what)?;
        let [b0, b1, b2, b3, ..] = b;
        Ok(match t {
            Type::I8 => f64::from(b0 as i8),
            Type::U8 => f64::from(b0),
            Type::I16 => f64::from(i16::from_be_bytes([b0, b1])),
            Type::U16 => f64::from(u16::from_be_bytes([b0, b1])),
            Type::I32 => f64::from(i32::from_be_bytes([b0, b1, b2, b3])),
            Type::U32 => f64::from(u32::from_be_bytes([b0, b1, b2, b3])),
            Type::I64 => i64::from_be_bytes(b) as f64,
            Type::U64 => u64::from_be_bytes(b) as f64,
            Type::F32 => f64::from(f32::from_be_bytes([b0, b1, b2, b3])),
            Type::F64 => f64::from_be_bytes(b),
        })
    }

    fn skip(&mut self, count: u64, t: Type, what: &str) -> Result<(), MeshIoError> {
        for _ in 0..count {
            self.value(t, what)?;
        }
        Ok(())
    }

    /// `count` triples of type `t`.
    fn vectors(&mut self, count: u64, t: Type, what: &str) -> Result<Vec<[f32; 3]>, MeshIoError> {
        let mut v = reserve_for(count);
        for _ in 0..count {
            let x = self.value(t, what)?;
            let y = self.value(t, what)?;
            let z = self.value(t, what)?;
            v.push([x as f32, y as f32, z as f32]);
        }
        Ok(v)
    }

    fn index(&mut self, t: Type, what: &str) -> Result<u32, MeshIoError> {
        let v = self.value(t, what)?;
        to_index(v).ok_or_else(|| self.input.malformed(format!("{what}: {v} is not an index")))
    }

    /// A cell section: `n` cells in `size` values (3.0), or `n` offsets and `size` connectivity
    /// entries (5.x).
    fn cells(
        &mut self,
        kind: Cells,
        words: &[String],
        triangles: &mut Vec<[u32; 3]>,
    ) -> Result<(), MeshIoError> {
        let what = words[0].as_str();
        let n = self.count(words.get(1), what)?;
        let size = self.count(words.get(2), what)?;
        let mut poly = Vec::new();
        let mut emit = |input: &Input<'_, R>, poly: &[u32], cell: u64| {
            if matches!(kind, Cells::Polygons | Cells::Strips) && poly.len() < 3 {
                return Err(input.malformed(format!(
                    "{what}: cell {cell} has {} points; it needs at least 3",
                    poly.len()
                )));
            }
            match kind {
                Cells::Polygons => fan(poly, triangles),
                // Every other triangle of a strip is wound the other way: swap its first two.
                Cells::Strips => triangles.extend((0..poly.len() - 2).map(|k| {
                    let [a, b, c] = [poly[k], poly[k + 1], poly[k + 2]];
                    if k % 2 == 0 { [a, b, c] } else { [b, a, c] }
                })),
                Cells::Vertices | Cells::Lines => {}
            }
            Ok(())
        };
        if self.version < 5 {
            // n cells, each its point count then its points, `size` values in all.
            let mut left = size;
            for cell in 0..n {
                if left == 0 {
                    return Err(self
                        .input
                        .malformed(format!("{what}: {n} cells do not fit in {size} values")));
                }
                let k = self.value(Type::I32, what)?;
                if !(k >= 0.0 && k < left as f64) {
                    return Err(self.input.malformed(format!(
                        "{what}: cell {cell} has {k} points, more than the {} values left",
                        left - 1
                    )));
                }
                left -= k as u64 + 1;
                poly.clear();
                for _ in 0..k as u64 {
                    poly.push(self.index(Type::I32, what)?);
                }
                emit(&*self.input, &poly, cell)?;
            }
            if left != 0 {
                return Err(self.input.malformed(format!(
                    "{what}: {n} cells fill {} of the {size} values announced",
                    size - left
                )));
            }
            return Ok(());
        }
        // n offsets (cells + 1, starting at 0) into `size` point indices.
        let line = self.expect_line("OFFSETS")?;
        let t = self.ty(line.get(1), "OFFSETS")?;
        let mut offsets: Vec<u64> = reserve_for(n);
        for _ in 0..n {
            let o = self.value(t, "OFFSETS")?;
            let last = offsets.last().copied().unwrap_or(0);
            if !(o >= last as f64 && o <= size as f64 && o.fract() == 0.0)
                || (offsets.is_empty() && o != 0.0)
            {
                return Err(self.input.malformed(format!(
                    "{what}: offset {o} is not in order (from 0 up to {size})"
                )));
            }
            offsets.push(o as u64);
        }
        if offsets.last().copied().unwrap_or(0) != size {
            return Err(self.input.malformed(format!(
                "{what}: the offsets end before the {size} connectivity entries"
            )));
        }
        let line = self.expect_line("CONNECTIVITY")?;
        let t = self.ty(line.get(1), "CONNECTIVITY")?;
        for (cell, w) in offsets.windows(2).enumerate() {
            poly.clear();
            for _ in w[0]..w[1] {
                poly.push(self.index(t, "CONNECTIVITY")?);
            }
            emit(&*self.input, &poly, cell as u64)?;
        }
        Ok(())
    }

    /// Skips lines up to a blank one (a METADATA block).
    fn skip_block(&mut self) -> Result<(), MeshIoError> {
        while self.input.line(&mut self.line)? {
            if self.line.trim_ascii().is_empty() {
                break;
            }
        }
        Ok(())
    }
}

pub(super) fn read<R: BufRead>(r: &mut R) -> Result<Mesh, MeshIoError> {
    let mut input = Input::new(r, "VTK");
    let mut line = Vec::new();
    input.line(&mut line)?;
    let Some(version) = line.strip_prefix(b"# vtk DataFile Version") else {
        return Err(input.malformed(
            "not a legacy VTK file: the first line is not \"# vtk DataFile Version …\"",
        ));
    };
    let version = String::from_utf8_lossy(version)
        .trim()
        .split('.')
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    if !input.line(&mut line)? {
        return Err(input.truncated("the title line"));
    }
    input.line(&mut line)?;
    let binary = match line.trim_ascii() {
        e if e.eq_ignore_ascii_case(b"ASCII") => false,
        e if e.eq_ignore_ascii_case(b"BINARY") => true,
        _ => return Err(input.malformed("the third line is neither ASCII nor BINARY")),
    };
    if binary {
        input.set_binary();
    }
    let mut v = Reader {
        input: &mut input,
        binary,
        version,
        line,
    };
    let mut mesh = Mesh::default();
    let mut dataset = false;
    // The section attributes belong to: point or cell data, and its count.
    let mut attributes: Option<(bool, u64)> = None;
    while let Some(words) = v.keyword_line()? {
        let keyword = words[0].to_ascii_uppercase();
        let word = |k: usize| words.get(k);
        if !dataset && keyword != "DATASET" && keyword != "FIELD" {
            return Err(v
                .input
                .malformed(format!("expected DATASET POLYDATA, found {:?}", words[0])));
        }
        // Attribute sections need POINT_DATA or CELL_DATA before them.
        let attribute_count = || {
            attributes.map(|(_, n)| n).ok_or_else(|| {
                v.input
                    .malformed(format!("{keyword} before POINT_DATA or CELL_DATA"))
            })
        };
        match keyword.as_str() {
            "DATASET" => {
                let kind = word(1).map_or("", String::as_str);
                if !kind.eq_ignore_ascii_case("POLYDATA") {
                    return Err(v.input.malformed(format!(
                        "dataset {kind:?}: only POLYDATA (a surface mesh) is read"
                    )));
                }
                dataset = true;
            }
            "POINTS" => {
                let n = v.count(word(1), "POINTS")?;
                let t = v.ty(word(2), "POINTS")?;
                mesh.positions = v.vectors(n, t, "POINTS")?;
            }
            "VERTICES" => v.cells(Cells::Vertices, &words, &mut mesh.triangles)?,
            "LINES" => v.cells(Cells::Lines, &words, &mut mesh.triangles)?,
            "POLYGONS" => v.cells(Cells::Polygons, &words, &mut mesh.triangles)?,
            "TRIANGLE_STRIPS" => v.cells(Cells::Strips, &words, &mut mesh.triangles)?,
            "POINT_DATA" | "CELL_DATA" => {
                let n = v.count(word(1), &keyword)?;
                let point = keyword == "POINT_DATA";
                if point && n != mesh.positions.len() as u64 {
                    return Err(v.input.malformed(format!(
                        "POINT_DATA {n} for {} points",
                        mesh.positions.len()
                    )));
                }
                attributes = Some((point, n));
            }
            "SCALARS" => {
                let n = attribute_count()?;
                let t = v.ty(word(2), "SCALARS")?;
                let components = match word(3) {
                    Some(c) => v.count(Some(c), "SCALARS")?,
                    None => 1,
                };
                v.expect_line("LOOKUP_TABLE")?;
                v.skip(n.saturating_mul(components), t, "SCALARS")?;
            }
            "COLOR_SCALARS" => {
                let n = attribute_count()?;
                let components = v.count(word(2), "COLOR_SCALARS")?;
                let t = if binary { Type::U8 } else { Type::F32 };
                v.skip(n.saturating_mul(components), t, "COLOR_SCALARS")?;
            }
            "LOOKUP_TABLE" => {
                let n = v.count(word(2), "LOOKUP_TABLE")?;
                let t = if binary { Type::U8 } else { Type::F32 };
                v.skip(n.saturating_mul(4), t, "LOOKUP_TABLE")?;
            }
            "NORMALS" | "VECTORS" => {
                let n = attribute_count()?;
                let t = v.ty(word(2), &keyword)?;
                let data = v.vectors(n, t, &keyword)?;
                let point = attributes.is_some_and(|(point, _)| point);
                if keyword == "NORMALS" && point && mesh.normals.is_empty() {
                    mesh.normals = data;
                }
            }
            "TENSORS" | "TENSORS6" => {
                let n = attribute_count()?;
                let t = v.ty(word(2), &keyword)?;
                let per = if keyword == "TENSORS" { 9 } else { 6 };
                v.skip(n.saturating_mul(per), t, &keyword)?;
            }
            "TEXTURE_COORDINATES" => {
                let n = attribute_count()?;
                let dim = v.count(word(2), "TEXTURE_COORDINATES")?;
                let t = v.ty(word(3), "TEXTURE_COORDINATES")?;
                v.skip(n.saturating_mul(dim), t, "TEXTURE_COORDINATES")?;
            }
            "GLOBAL_IDS" | "PEDIGREE_IDS" => {
                let n = attribute_count()?;
                let t = v.ty(word(2), &keyword)?;
                v.skip(n, t, &keyword)?;
            }
            "FIELD" => {
                let arrays = v.count(word(2), "FIELD")?;
                let mut read = 0;
                while read < arrays {
                    let Some(array) = v.keyword_line()? else {
                        return Err(v.input.truncated("FIELD"));
                    };
                    // An array's METADATA block follows its data and is not an array.
                    if array[0] == "METADATA" {
                        v.skip_block()?;
                        continue;
                    }
                    read += 1;
                    if array[0] == "NULL_ARRAY" {
                        continue;
                    }
                    let components = v.count(array.get(1), "FIELD array")?;
                    let tuples = v.count(array.get(2), "FIELD array")?;
                    let t = v.ty(array.get(3), "FIELD array")?;
                    v.skip(components.saturating_mul(tuples), t, "FIELD array")?;
                }
            }
            "METADATA" => v.skip_block()?,
            _ => {
                return Err(v
                    .input
                    .malformed(format!("unsupported section {:?}", words[0])));
            }
        }
    }
    if !dataset {
        return Err(v.input.truncated("DATASET POLYDATA"));
    }
    Ok(mesh)
}
