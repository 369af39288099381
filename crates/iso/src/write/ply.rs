//! PLY (Stanford polygon format): binary little-endian or ASCII out; any encoding, property types
//! and extra elements in.

use std::io::{BufRead, BufWriter, Write};

use super::input::{Input, Number};
use super::{MeshIoError, MeshSource, fan, reserve_for, to_index};
use crate::mesh::Mesh;

pub(super) fn write(
    src: &mut dyn MeshSource,
    ascii: bool,
    w: &mut impl Write,
) -> Result<(), MeshIoError> {
    let mut o = BufWriter::with_capacity(1 << 16, w);
    let normals = src.has_normals();
    let encoding = if ascii {
        "ascii"
    } else {
        "binary_little_endian"
    };
    write!(
        o,
        "ply\nformat {encoding} 1.0\ncomment written by brickvol\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n",
        src.vertex_count()
    )?;
    if normals {
        o.write_all(b"property float nx\nproperty float ny\nproperty float nz\n")?;
    }
    write!(
        o,
        "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        src.triangle_count()
    )?;
    // The indices fit an int: `check_counts` allows at most 2^31 vertices.
    let mut record = [0u8; 24];
    src.vertices(&mut |ps, ns| {
        for (i, p) in ps.iter().enumerate() {
            if ascii {
                write!(o, "{} {} {}", p[0], p[1], p[2])?;
                if normals {
                    let n = ns[i];
                    write!(o, " {} {} {}", n[0], n[1], n[2])?;
                }
                o.write_all(b"\n")?;
            } else {
                put_le(&mut record[..12], p);
                if normals {
                    put_le(&mut record[12..], &ns[i]);
                    o.write_all(&record)?;
                } else {
                    o.write_all(&record[..12])?;
                }
            }
        }
        Ok(())
    })?;
    let mut face = [3u8; 13];
    src.triangles(&mut |ts| {
        for t in ts {
            if ascii {
                writeln!(o, "3 {} {} {}", t[0], t[1], t[2])?;
            } else {
                for (k, i) in t.iter().enumerate() {
                    face[1 + 4 * k..5 + 4 * k].copy_from_slice(&i.to_le_bytes());
                }
                o.write_all(&face)?;
            }
        }
        Ok(())
    })?;
    o.flush()?;
    Ok(())
}

fn put_le(out: &mut [u8], v: &[f32; 3]) {
    for (o, c) in out.chunks_exact_mut(4).zip(v) {
        o.copy_from_slice(&c.to_le_bytes());
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Property {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

struct Element {
    name: String,
    count: u64,
    properties: Vec<(String, Property)>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Encoding {
    Ascii,
    Little,
    Big,
}

struct Body<'i, 'r, R: BufRead> {
    input: &'i mut Input<'r, R>,
    encoding: Encoding,
}

impl<R: BufRead> Body<'_, '_, R> {
    /// One value of type `t`, as an f64 (exact for every PLY type; a `float` is parsed as an f32
    /// so that ASCII positions come back bit for bit).
    fn value(&mut self, t: Scalar, what: &str) -> Result<f64, MeshIoError> {
        if self.encoding == Encoding::Ascii {
            let kind = match t {
                Scalar::F32 => Number::F32,
                Scalar::F64 => Number::F64,
                _ => Number::Int,
            };
            return self.input.number(kind, &t, what);
        }
        let mut b = [0u8; 8];
        self.input.read_exact(&mut b[..t.size()], what)?;
        if self.encoding == Encoding::Big {
            b[..t.size()].reverse();
        }
        let [b0, b1, b2, b3, b4, b5, b6, b7] = b;
        Ok(match t {
            Scalar::I8 => f64::from(b0 as i8),
            Scalar::U8 => f64::from(b0),
            Scalar::I16 => f64::from(i16::from_le_bytes([b0, b1])),
            Scalar::U16 => f64::from(u16::from_le_bytes([b0, b1])),
            Scalar::I32 => f64::from(i32::from_le_bytes([b0, b1, b2, b3])),
            Scalar::U32 => f64::from(u32::from_le_bytes([b0, b1, b2, b3])),
            Scalar::F32 => f64::from(f32::from_le_bytes([b0, b1, b2, b3])),
            Scalar::F64 => f64::from_le_bytes([b0, b1, b2, b3, b4, b5, b6, b7]),
        })
    }

    /// A list's length: a whole, non-negative number.
    fn length(&mut self, t: Scalar, what: &str) -> Result<u64, MeshIoError> {
        let v = self.value(t, what)?;
        if v >= 0.0 && v.fract() == 0.0 {
            Ok(v as u64)
        } else {
            Err(self
                .input
                .malformed(format!("{what}: a list of length {v}")))
        }
    }

    /// Reads one property and drops it.
    fn skip(&mut self, p: Property, what: &str) -> Result<(), MeshIoError> {
        match p {
            Property::Scalar(t) => {
                self.value(t, what)?;
            }
            Property::List { count, item } => {
                for _ in 0..self.length(count, what)? {
                    self.value(item, what)?;
                }
            }
        }
        Ok(())
    }
}

pub(super) fn read<R: BufRead>(r: &mut R) -> Result<Mesh, MeshIoError> {
    let mut input = Input::new(r, "PLY");
    let mut line = Vec::new();
    if !input.line(&mut line)? || line.trim_ascii() != b"ply" {
        return Err(input.malformed("not a PLY file: the first line is not \"ply\""));
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        if !input.line(&mut line)? {
            return Err(input.truncated("the header (no end_header line)"));
        }
        let text = String::from_utf8_lossy(&line);
        let words: Vec<&str> = text.split_ascii_whitespace().collect();
        match words[..] {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["end_header"] => break,
            ["format", e, _version] => {
                encoding = Some(match e {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::Little,
                    "binary_big_endian" => Encoding::Big,
                    _ => return Err(input.malformed(format!("unknown encoding {e:?}"))),
                })
            }
            ["element", name, count] => {
                let Ok(count) = count.parse() else {
                    return Err(input.malformed(format!("element {name}: bad count {count:?}")));
                };
                elements.push(Element {
                    name: name.to_owned(),
                    count,
                    properties: Vec::new(),
                });
            }
            ["property", ..] => {
                let Some(element) = elements.last_mut() else {
                    return Err(input.malformed("a property before any element"));
                };
                let scalar = |name: &str| {
                    Scalar::parse(name)
                        .ok_or_else(|| input.malformed(format!("unknown property type {name:?}")))
                };
                let (name, property) = match words[1..] {
                    ["list", count, item, name] => (
                        name,
                        Property::List {
                            count: scalar(count)?,
                            item: scalar(item)?,
                        },
                    ),
                    [t, name] => (name, Property::Scalar(scalar(t)?)),
                    _ => return Err(input.malformed(format!("bad property line {text:?}"))),
                };
                element.properties.push((name.to_owned(), property));
            }
            _ => return Err(input.malformed(format!("unknown header line {text:?}"))),
        }
    }
    let Some(encoding) = encoding else {
        return Err(input.malformed("the header has no format line"));
    };
    if encoding != Encoding::Ascii {
        input.set_binary();
    }
    let mut body = Body {
        input: &mut input,
        encoding,
    };
    let mut mesh = Mesh::default();
    let (mut seen_vertex, mut seen_face) = (false, false);
    for element in &elements {
        // A record without properties reads nothing, so its count is not looped over (it may
        // be anything a corrupt header says).
        if element.properties.is_empty() {
            continue;
        }
        match element.name.as_str() {
            "vertex" if !seen_vertex => {
                seen_vertex = true;
                read_vertices(&mut body, element, &mut mesh)?;
            }
            "face" if !seen_face => {
                seen_face = true;
                read_faces(&mut body, element, &mut mesh)?;
            }
            _ => {
                let what = format!("the {} element", element.name);
                for _ in 0..element.count {
                    for &(_, p) in &element.properties {
                        body.skip(p, &what)?;
                    }
                }
            }
        }
    }
    Ok(mesh)
}

fn read_vertices<R: BufRead>(
    body: &mut Body<'_, '_, R>,
    element: &Element,
    mesh: &mut Mesh,
) -> Result<(), MeshIoError> {
    // Which of x y z nx ny nz each property is.
    let slot = |name: &str| {
        ["x", "y", "z", "nx", "ny", "nz"]
            .iter()
            .position(|&s| s == name)
    };
    let slots: Vec<Option<usize>> = element
        .properties
        .iter()
        .map(|(name, p)| slot(name).filter(|_| matches!(p, Property::Scalar(_))))
        .collect();
    let has = |s: usize| slots.contains(&Some(s));
    if !(has(0) && has(1) && has(2)) {
        return Err(body
            .input
            .malformed("the vertex element has no x, y and z properties"));
    }
    let normals = has(3) && has(4) && has(5);
    mesh.positions = reserve_for(element.count);
    if normals {
        mesh.normals = reserve_for(element.count);
    }
    let mut v = [0f64; 6];
    for _ in 0..element.count {
        for (&(_, p), &s) in element.properties.iter().zip(&slots) {
            match (p, s) {
                (Property::Scalar(t), Some(s)) => v[s] = body.value(t, "the vertex element")?,
                _ => body.skip(p, "the vertex element")?,
            }
        }
        mesh.positions.push([v[0] as f32, v[1] as f32, v[2] as f32]);
        if normals {
            mesh.normals.push([v[3] as f32, v[4] as f32, v[5] as f32]);
        }
    }
    Ok(())
}

fn read_faces<R: BufRead>(
    body: &mut Body<'_, '_, R>,
    element: &Element,
    mesh: &mut Mesh,
) -> Result<(), MeshIoError> {
    let Some(target) = element.properties.iter().position(|(name, p)| {
        matches!(p, Property::List { .. }) && (name == "vertex_indices" || name == "vertex_index")
    }) else {
        return Err(body
            .input
            .malformed("the face element has no list property vertex_indices"));
    };
    mesh.triangles = reserve_for(element.count);
    let mut poly = Vec::new();
    for face in 0..element.count {
        for (k, &(_, p)) in element.properties.iter().enumerate() {
            match p {
                Property::List { count, item } if k == target => {
                    let n = body.length(count, "the face element")?;
                    if n < 3 {
                        return Err(body.input.malformed(format!(
                            "face {face} has {n} vertices; a face needs at least 3"
                        )));
                    }
                    poly.clear();
                    for _ in 0..n {
                        let v = body.value(item, "the face element")?;
                        let Some(i) = to_index(v) else {
                            return Err(body
                                .input
                                .malformed(format!("face {face}: {v} is not a vertex index")));
                        };
                        poly.push(i);
                    }
                    fan(&poly, &mut mesh.triangles);
                }
                _ => body.skip(p, "the face element")?,
            }
        }
    }
    Ok(())
}
