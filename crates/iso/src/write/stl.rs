//! STL: binary or ASCII out, with facet normals computed from the triangles; either in (told
//! apart by their first bytes), with exactly equal positions merged into shared vertices.

use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::io::{BufRead, BufWriter, Read, Write};

use super::input::Input;
use super::{MeshIoError, MeshSource, RESERVE, facet_normal, fan, reserve_for};
use crate::mesh::Mesh;

/// The binary header: anything but "solid" at the start, which readers take for ASCII.
const HEADER: &[u8] = b"binary STL written by brickvol";

pub(super) fn write(
    src: &mut dyn MeshSource,
    ascii: bool,
    w: &mut impl Write,
) -> Result<(), MeshIoError> {
    // Facets repeat their corners: the positions (12 bytes a vertex) are held while the
    // triangles stream.
    let mut positions = Vec::with_capacity(src.vertex_count());
    src.positions(&mut |ps| {
        positions.extend_from_slice(ps);
        Ok(())
    })?;
    let mesh = Mesh {
        positions,
        normals: Vec::new(),
        triangles: Vec::new(),
    };
    let mut o = BufWriter::with_capacity(1 << 16, w);
    let corners = |t: &[u32; 3]| t.map(|i| mesh.positions[i as usize]);
    if ascii {
        o.write_all(b"solid brickvol\n")?;
        src.triangles(&mut |ts| {
            for t in ts {
                let p = corners(t);
                let n = facet_normal(p);
                writeln!(o, "facet normal {} {} {}\nouter loop", n[0], n[1], n[2])?;
                for v in p {
                    writeln!(o, "vertex {} {} {}", v[0], v[1], v[2])?;
                }
                o.write_all(b"endloop\nendfacet\n")?;
            }
            Ok(())
        })?;
        o.write_all(b"endsolid brickvol\n")?;
    } else {
        let mut header = [0u8; 80];
        header[..HEADER.len()].copy_from_slice(HEADER);
        o.write_all(&header)?;
        // `check_counts` allows at most u32::MAX triangles.
        o.write_all(&(src.triangle_count() as u32).to_le_bytes())?;
        // Normal, three corners, and a zero attribute byte count.
        let mut facet = [0u8; 50];
        src.triangles(&mut |ts| {
            for t in ts {
                let p = corners(t);
                let n = facet_normal(p);
                for (k, c) in n.iter().chain(p.as_flattened()).enumerate() {
                    facet[4 * k..4 * k + 4].copy_from_slice(&c.to_le_bytes());
                }
                o.write_all(&facet)?;
            }
            Ok(())
        })?;
    }
    o.flush()?;
    Ok(())
}

pub(super) fn read<R: BufRead>(r: &mut R) -> Result<Mesh, MeshIoError> {
    // ASCII starts with "solid" and has no NUL byte. A binary header may start with "solid" too
    // (some writers do that), but a NUL byte comes soon: in the header's padding, or in the
    // triangle count (its high byte, below 2^24 triangles).
    let mut head = [0u8; 84];
    let n = Input::new(r, "STL").read_up_to(&mut head)?;
    let head = &head[..n];
    let ascii = head.starts_with(b"solid") && !head.contains(&0);
    let mut r = head.chain(r);
    let mut input = Input::new(&mut r, "STL");
    if ascii {
        read_ascii(&mut input)
    } else {
        input.set_binary();
        read_binary(&mut input)
    }
}

/// Positions merged by value: the index of each distinct position, in first-seen order.
#[derive(Default)]
struct Vertices {
    index: HashMap<[u32; 3], u32>,
    positions: Vec<[f32; 3]>,
}

impl Vertices {
    /// The index of `p`; `None` past 2^32 distinct positions, which `u32` indices cannot name.
    fn get(&mut self, p: [f32; 3]) -> Option<u32> {
        // Equal as floats: −0 is 0.
        let key = p.map(|c| if c == 0.0 { 0 } else { c.to_bits() });
        match self.index.entry(key) {
            Entry::Occupied(e) => Some(*e.get()),
            Entry::Vacant(e) => {
                let i = u32::try_from(self.positions.len()).ok()?;
                self.positions.push(p);
                Some(*e.insert(i))
            }
        }
    }
}

const TOO_MANY: &str = "more than 2^32 distinct vertices, more than u32 indices can name";

fn read_binary<R: BufRead>(input: &mut Input<'_, R>) -> Result<Mesh, MeshIoError> {
    let _header: [u8; 80] = input.array("the header")?;
    let count = u32::from_le_bytes(input.array("the triangle count")?);
    let mut vertices = Vertices::default();
    let mut triangles = reserve_for(count.into());
    for _ in 0..count {
        let facet: [u8; 50] = input.array("the facets")?;
        let f = |k: usize| f32::from_le_bytes([facet[k], facet[k + 1], facet[k + 2], facet[k + 3]]);
        // Skip the stored normal (12 bytes): the triangle's winding says the same.
        let corner = |c: usize| [f(12 + 12 * c), f(16 + 12 * c), f(20 + 12 * c)];
        let mut t = [0; 3];
        for (c, i) in t.iter_mut().enumerate() {
            *i = vertices
                .get(corner(c))
                .ok_or_else(|| input.malformed(TOO_MANY))?;
        }
        triangles.push(t);
    }
    Ok(Mesh {
        positions: vertices.positions,
        normals: Vec::new(),
        triangles,
    })
}

fn read_ascii<R: BufRead>(input: &mut Input<'_, R>) -> Result<Mesh, MeshIoError> {
    let mut vertices = Vertices::default();
    let mut triangles = Vec::with_capacity(RESERVE);
    let mut line = Vec::new();
    input.expect_word("solid")?;
    input.line(&mut line)?; // the solid's name
    let mut poly = Vec::new();
    loop {
        let Some(word) = input.token()? else {
            return Err(input.truncated("a solid (no endsolid)"));
        };
        if word.eq_ignore_ascii_case("endsolid") {
            input.line(&mut line)?;
            // Another solid may follow; their triangles are read as one mesh.
            match input.token()? {
                None => break,
                Some(w) if w.eq_ignore_ascii_case("solid") => {
                    input.line(&mut line)?;
                    continue;
                }
                Some(w) => {
                    let w = w.to_owned();
                    return Err(input.malformed(format!("expected solid, found {w:?}")));
                }
            }
        }
        if !word.eq_ignore_ascii_case("facet") {
            let word = word.to_owned();
            return Err(input.malformed(format!("expected facet or endsolid, found {word:?}")));
        }
        input.expect_word("normal")?;
        for _ in 0..3 {
            input.f32("the facet normal")?;
        }
        input.expect_word("outer")?;
        input.expect_word("loop")?;
        poly.clear();
        loop {
            let word = input.expect("the facet's vertices")?;
            if word.eq_ignore_ascii_case("endloop") {
                break;
            }
            if !word.eq_ignore_ascii_case("vertex") {
                let word = word.to_owned();
                return Err(input.malformed(format!("expected vertex or endloop, found {word:?}")));
            }
            let p = [
                input.f32("a vertex")?,
                input.f32("a vertex")?,
                input.f32("a vertex")?,
            ];
            let Some(i) = vertices.get(p) else {
                return Err(input.malformed(TOO_MANY));
            };
            poly.push(i);
        }
        if poly.len() < 3 {
            return Err(input.malformed(format!(
                "a facet of {} vertices; a facet needs at least 3",
                poly.len()
            )));
        }
        input.expect_word("endfacet")?;
        fan(&poly, &mut triangles);
    }
    Ok(Mesh {
        positions: vertices.positions,
        normals: Vec::new(),
        triangles,
    })
}
