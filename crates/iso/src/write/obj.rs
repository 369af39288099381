//! Wavefront OBJ: `v`, `vn` and `f` out; `v`, `vn` and `f` in any of its index forms, other
//! statements ignored.

use std::io::{BufRead, BufWriter, Write};

use super::input::Input;
use super::{MeshIoError, MeshSource, fan};
use crate::mesh::Mesh;

pub(super) fn write(src: &mut dyn MeshSource, w: &mut impl Write) -> Result<(), MeshIoError> {
    let mut o = BufWriter::with_capacity(1 << 16, w);
    writeln!(
        o,
        "# written by brickvol: {} vertices, {} triangles",
        src.vertex_count(),
        src.triangle_count()
    )?;
    src.positions(&mut |ps| {
        for p in ps {
            writeln!(o, "v {} {} {}", p[0], p[1], p[2])?;
        }
        Ok(())
    })?;
    let normals = src.has_normals();
    if normals {
        src.normals(&mut |ns| {
            for n in ns {
                writeln!(o, "vn {} {} {}", n[0], n[1], n[2])?;
            }
            Ok(())
        })?;
    }
    // OBJ indices are 1-based; vertex i has normal i.
    src.triangles(&mut |ts| {
        for t in ts {
            let [a, b, c] = t.map(|i| u64::from(i) + 1);
            if normals {
                writeln!(o, "f {a}//{a} {b}//{b} {c}//{c}")?;
            } else {
                writeln!(o, "f {a} {b} {c}")?;
            }
        }
        Ok(())
    })?;
    o.flush()?;
    Ok(())
}

/// No normal given for a vertex yet.
const NONE: u32 = u32::MAX;

pub(super) fn read<R: BufRead>(r: &mut R) -> Result<Mesh, MeshIoError> {
    let mut input = Input::new(r, "OBJ");
    let mut mesh = Mesh::default();
    let mut normals: Vec<[f32; 3]> = Vec::new();
    // The normal each vertex takes: that of the first face corner naming it.
    let mut vertex_normal: Vec<u32> = Vec::new();
    // Every corner names the normal of its own index (what `write` emits), or there are no faces:
    // the normals are taken as they are.
    let mut identity = true;
    // Every corner names a normal.
    let mut every_corner = true;
    let mut line = Vec::new();
    let mut poly: Vec<(u32, Option<u32>)> = Vec::new();
    let mut corners: Vec<u32> = Vec::new();
    while input.line(&mut line)? {
        // A trailing backslash continues the statement on the next line.
        while line.last() == Some(&b'\\') {
            line.pop();
            let mut next = Vec::new();
            input.line(&mut next)?;
            line.push(b' ');
            line.extend_from_slice(&next);
        }
        let text = String::from_utf8_lossy(&line);
        let text = text.split('#').next().unwrap_or_default();
        let mut words = text.split_ascii_whitespace();
        let Some(keyword) = words.next() else {
            continue;
        };
        match keyword {
            "v" | "vn" => {
                let mut p = [0f32; 3];
                for c in &mut p {
                    let word = words.next().unwrap_or_default();
                    *c = word.parse().map_err(|_| {
                        input.malformed(format!("{keyword}: expected a number, found {word:?}"))
                    })?;
                }
                if keyword == "v" {
                    mesh.positions.push(p);
                } else {
                    normals.push(p);
                }
            }
            "f" => {
                poly.clear();
                for word in words {
                    let mut parts = word.split('/');
                    let v = parts.next().unwrap_or_default();
                    let _texture = parts.next();
                    let n = parts.next().filter(|n| !n.is_empty());
                    if parts.next().is_some() {
                        return Err(input.malformed(format!("bad face corner {word:?}")));
                    }
                    let v = resolve(&input, v, mesh.positions.len(), "vertex")?;
                    let n = n
                        .map(|n| resolve(&input, n, normals.len(), "normal"))
                        .transpose()?;
                    poly.push((v, n));
                }
                if poly.len() < 3 {
                    return Err(input.malformed(format!(
                        "a face of {} vertices; a face needs at least 3",
                        poly.len()
                    )));
                }
                vertex_normal.resize(mesh.positions.len(), NONE);
                corners.clear();
                for &(v, n) in &poly {
                    corners.push(v);
                    match n {
                        Some(n) => {
                            identity &= n == v;
                            let slot = &mut vertex_normal[v as usize];
                            if *slot == NONE {
                                *slot = n;
                            }
                        }
                        None => every_corner = false,
                    }
                }
                fan(&corners, &mut mesh.triangles);
            }
            // Texture coordinates, groups, materials, smoothing, lines, points: not ours.
            _ => {}
        }
    }
    if normals.len() == mesh.positions.len() && identity && every_corner {
        mesh.normals = normals;
    } else if every_corner && !mesh.triangles.is_empty() {
        vertex_normal.resize(mesh.positions.len(), NONE);
        mesh.normals = vertex_normal
            .iter()
            .map(|&n| normals.get(n as usize).copied().unwrap_or_default())
            .collect();
    }
    Ok(mesh)
}

/// An OBJ index (1-based, or negative counting back from the last one defined) as a 0-based one.
fn resolve<R: BufRead>(
    input: &Input<'_, R>,
    word: &str,
    count: usize,
    what: &str,
) -> Result<u32, MeshIoError> {
    let i = word
        .parse::<i64>()
        .ok()
        .and_then(|i| match i {
            0 => None,
            1.. => Some(i - 1),
            _ => Some(count as i64 + i),
        })
        .filter(|&i| (0..count as i64).contains(&i) && i < i64::from(u32::MAX));
    i.map(|i| i as u32).ok_or_else(|| {
        input.malformed(format!(
            "{what} index {word:?} out of range ({count} defined so far)"
        ))
    })
}
