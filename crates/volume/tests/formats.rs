//! Cross-format tests: writer → reader round trips for every stored type, dispatch through
//! [`open`], and a fuzz of every parser with truncated, mutated and random files (errors, never
//! panics).

use std::io::Write;
use std::path::Path;

use brickvol_volume::{
    Grid, OpenOptions, ScalarType, VolumeReader, create_writer, formats, open, read_all,
};
use proptest::prelude::*;

/// Deterministic test voxels of `scalar` including the type's extremes.
fn voxels(scalar: ScalarType, n: usize, seed: u64) -> Vec<u8> {
    let mut x = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = move || {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        x >> 33
    };
    let mut out = Vec::with_capacity(n * scalar.size());
    for i in 0..n {
        let r = next();
        match scalar {
            ScalarType::U8 => out.push(match i % 5 {
                0 => 0,
                1 => 255,
                _ => r as u8,
            }),
            ScalarType::U16 => out.extend_from_slice(
                &match i % 5 {
                    0 => 0,
                    1 => u16::MAX,
                    _ => r as u16,
                }
                .to_le_bytes(),
            ),
            ScalarType::I16 => out.extend_from_slice(
                &match i % 5 {
                    0 => i16::MIN,
                    1 => i16::MAX,
                    _ => r as i16,
                }
                .to_le_bytes(),
            ),
            ScalarType::F32 => out.extend_from_slice(
                &match i % 7 {
                    0 => f32::NAN,
                    1 => f32::INFINITY,
                    2 => -0.0,
                    3 => f32::MIN_POSITIVE,
                    4 => f32::MAX,
                    _ => (r as f32 - 1e9) / 1234.5,
                }
                .to_le_bytes(),
            ),
        }
    }
    out
}

/// Byte-equal, except that any NaN equals any NaN.
fn same_voxels(scalar: ScalarType, a: &[u8], b: &[u8]) -> bool {
    if scalar != ScalarType::F32 {
        return a == b;
    }
    let (a, b): (&[f32], &[f32]) = (bytemuck::cast_slice(a), bytemuck::cast_slice(b));
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()))
}

#[test]
fn writers_round_trip_every_type_and_shape() {
    let dir = tempfile::tempdir().unwrap();
    let shapes = [[1, 1, 1], [3, 5, 7], [17, 1, 2], [1, 9, 1], [2, 2, 33]];
    let mut count = 0;
    for (si, dims) in shapes.into_iter().enumerate() {
        let grid = Grid::new(dims)
            .with_spacing([0.1 * (si + 1) as f64, 1.0 / 3.0, 2.5])
            .with_origin([-12.75, 0.0, 1e-3 * si as f64]);
        for scalar in ScalarType::ALL {
            let n = dims.iter().product::<usize>();
            let data = voxels(scalar, n, si as u64);
            let sb = dims[0] * dims[1] * scalar.size();
            for ext in ["raw", "nrrd", "vtk"] {
                let path = dir.path().join(format!("v{si}_{}.{ext}", scalar.name()));
                let mut w = create_writer(&path, grid, scalar).unwrap();
                // Slices in uneven batches: one, then the rest.
                w.write_slices(&data[..sb]).unwrap();
                w.write_slices(&data[sb..]).unwrap();
                w.finish().unwrap();

                let mut r = open(&path, &OpenOptions::default()).unwrap();
                let info = r.info().clone();
                assert_eq!(info.scalar, scalar, "{}", path.display());
                assert_eq!(info.grid, grid, "{}", path.display());
                let all = read_all(r.as_mut()).unwrap();
                assert!(same_voxels(scalar, &all, &data), "{}", path.display());
                // Memory-mapped readers take slices in any order.
                let z = dims[2] - 1;
                let mut last = vec![0u8; sb];
                r.read_slices(z, &mut last).unwrap();
                assert!(same_voxels(scalar, &last, &data[z * sb..]));
                assert!(r.warnings().is_empty(), "{:?}", r.warnings());
                count += 1;
            }
        }
    }
    assert_eq!(count, 5 * 4 * 3);
}

fn gz(data: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(data).unwrap();
    e.finish().unwrap()
}

/// A minimal little-endian NIfTI-1 header (i16, 2x3x4, vox_offset 352) plus data.
fn nifti_file(magic: &[u8; 4]) -> (Vec<u8>, Vec<i16>) {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (i, d) in [3i16, 2, 3, 4, 1, 1, 1, 1].iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&4i16.to_le_bytes());
    h[72..74].copy_from_slice(&16i16.to_le_bytes());
    for (i, p) in [1.0f32, 1.0, 1.0, 1.0].iter().enumerate() {
        h[76 + 4 * i..80 + 4 * i].copy_from_slice(&p.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[344..348].copy_from_slice(magic);
    let vals: Vec<i16> = (0..24).map(|v| v * 7 - 80).collect();
    for v in &vals {
        h.extend_from_slice(&v.to_le_bytes());
    }
    (h, vals)
}

#[test]
fn open_dispatches_by_name_and_content() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (nii, vals) = nifti_file(b"n+1\0");
    std::fs::write(d.join("a.nii"), &nii).unwrap();
    std::fs::write(d.join("a.nii.gz"), gz(&nii)).unwrap();
    // A gzip file named .nii is still read (by content).
    std::fs::write(d.join("zipped.nii"), gz(&nii)).unwrap();
    let (mut pair, _) = nifti_file(b"ni1\0");
    pair[108..112].copy_from_slice(&0f32.to_le_bytes());
    std::fs::write(d.join("P.hdr"), &pair[..348]).unwrap();
    std::fs::write(d.join("P.img"), &pair[352..]).unwrap();
    for name in ["a.nii", "a.nii.gz", "zipped.nii", "P.hdr", "P.img"] {
        let mut r = open(&d.join(name), &OpenOptions::default()).unwrap();
        assert_eq!(r.info().format, "nifti", "{name}");
        let all = read_all(r.as_mut()).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, i16>(&all), &vals[..], "{name}");
    }
    let stack = d.join("stack");
    std::fs::create_dir(&stack).unwrap();
    for z in 0..3u8 {
        formats::slices::write_png_slice(
            &stack.join(format!("img{z}.png")),
            2,
            2,
            ScalarType::U8,
            &[z; 4],
        )
        .unwrap();
    }
    let mut r = open(&stack, &OpenOptions::default()).unwrap();
    assert_eq!(
        read_all(r.as_mut()).unwrap(),
        [0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2]
    );
}

/// Opens `path` with `opener` and, if that works, reads every slice one at a time (the way the
/// build does). Errors are fine; panics fail the test.
fn exercise(opener: fn(&Path) -> brickvol_volume::Result<Box<dyn VolumeReader>>, path: &Path) {
    let Ok(mut r) = opener(path) else { return };
    let sb = r.info().slice_bytes();
    let nz = r.info().grid.dims[2];
    // Sizes were validated against the file, but keep the test's own memory bounded.
    if sb == 0 || sb > 1 << 24 {
        return;
    }
    let mut buf = vec![0u8; sb];
    for z in 0..nz.min(4096) {
        if r.read_slices(z, &mut buf).is_err() {
            break;
        }
    }
    let _ = r.warnings();
}

struct Sample {
    name: &'static str,
    bytes: Vec<u8>,
    /// How far into the file mutations land (the header).
    header: usize,
    opener: fn(&Path) -> brickvol_volume::Result<Box<dyn VolumeReader>>,
}

fn samples() -> Vec<Sample> {
    let mut out = Vec::new();
    let nrrd_head = "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 3 4\nspace directions: \
                     (1,0,0) (0,1,0) (0,0,1)\nendian: little\nencoding: raw\nbyte skip: 0\n\
                     line skip: 0\nspace origin: (0,0,0)\n\n";
    let data: Vec<u8> = (0..48u8).collect();
    let mut nrrd = nrrd_head.as_bytes().to_vec();
    nrrd.extend_from_slice(&data);
    out.push(Sample {
        name: "a.nrrd",
        header: nrrd_head.len(),
        bytes: nrrd,
        opener: formats::open_nrrd,
    });
    let gz_head = nrrd_head.replace("encoding: raw", "encoding: gzip");
    let mut nrrd_gz = gz_head.as_bytes().to_vec();
    nrrd_gz.extend_from_slice(&gz(&data));
    out.push(Sample {
        name: "g.nrrd",
        header: nrrd_gz.len(),
        bytes: nrrd_gz,
        opener: formats::open_nrrd,
    });
    let txt_head = nrrd_head.replace("encoding: raw", "encoding: ascii");
    let mut nrrd_txt = txt_head.as_bytes().to_vec();
    nrrd_txt.extend_from_slice(b"1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22 23 24\n");
    out.push(Sample {
        name: "t.nrrd",
        header: nrrd_txt.len(),
        bytes: nrrd_txt,
        opener: formats::open_nrrd,
    });
    let (nii, _) = nifti_file(b"n+1\0");
    out.push(Sample {
        name: "a.nii",
        header: 352,
        bytes: nii.clone(),
        opener: formats::open_nifti,
    });
    let nii_gz = gz(&nii);
    out.push(Sample {
        name: "a.nii.gz",
        header: nii_gz.len(),
        bytes: nii_gz,
        opener: formats::open_nifti,
    });
    let vtk_head = "# vtk DataFile Version 3.0\nfuzz\nBINARY\nDATASET STRUCTURED_POINTS\n\
                    DIMENSIONS 2 3 4\nSPACING 1 1 1\nORIGIN 0 0 0\nPOINT_DATA 24\n\
                    SCALARS s short 1\nLOOKUP_TABLE default\n";
    let mut vtk = vtk_head.as_bytes().to_vec();
    vtk.extend_from_slice(&data);
    out.push(Sample {
        name: "b.vtk",
        header: vtk_head.len(),
        bytes: vtk,
        opener: formats::open_vtk,
    });
    let ascii_head = vtk_head.replace("BINARY", "ASCII");
    let mut vtk_a = ascii_head.as_bytes().to_vec();
    vtk_a.extend_from_slice(b"-1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22 23 24\n");
    let color_head = "# vtk DataFile Version 5.1\nfuzz\nASCII\nDATASET STRUCTURED_POINTS\n\
                      DIMENSIONS 2 3 4\nPOINT_DATA 24\nCOLOR_SCALARS c 1\n";
    let mut vtk_c = color_head.as_bytes().to_vec();
    for i in 0..24 {
        vtk_c.extend_from_slice(format!("{:.6} ", i as f64 / 255.0).as_bytes());
    }
    out.push(Sample {
        name: "c.vtk",
        header: vtk_c.len(),
        bytes: vtk_c,
        opener: formats::open_vtk,
    });
    out.push(Sample {
        name: "a.vtk",
        header: vtk_a.len(),
        bytes: vtk_a,
        opener: formats::open_vtk,
    });
    out
}

#[test]
fn every_sample_is_valid_before_fuzzing() {
    let dir = tempfile::tempdir().unwrap();
    for s in samples() {
        let p = dir.path().join(s.name);
        std::fs::write(&p, &s.bytes).unwrap();
        let mut r = (s.opener)(&p).unwrap_or_else(|e| panic!("{}: {e}", s.name));
        assert_eq!(r.info().grid.dims, [2, 3, 4], "{}", s.name);
        read_all(r.as_mut()).unwrap_or_else(|e| panic!("{}: {e}", s.name));
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    /// Truncations and byte mutations of valid headers: every outcome is Ok or an error.
    #[test]
    fn mutated_files_never_panic(
        which in 0usize..8,
        cut in 0.0f64..=1.0,
        edits in proptest::collection::vec((0.0f64..1.0, any::<u8>()), 0..6),
        digit_edits in proptest::collection::vec((0.0f64..1.0, 0u8..10), 0..3),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let s = &samples()[which];
        let mut bytes = s.bytes.clone();
        for (at, b) in edits {
            let i = (at * s.header as f64) as usize;
            if i < bytes.len() {
                bytes[i] = b;
            }
        }
        // Digits for digits: turns sizes and offsets into other (often huge) numbers.
        for (at, d) in digit_edits {
            let i = (at * s.header as f64) as usize;
            if i < bytes.len() && bytes[i].is_ascii_digit() {
                bytes[i] = b'0' + d;
            }
        }
        let keep = if cut > 0.9 { bytes.len() } else { (cut / 0.9 * bytes.len() as f64) as usize };
        bytes.truncate(keep);
        let p = dir.path().join(s.name);
        std::fs::write(&p, &bytes).unwrap();
        exercise(s.opener, &p);
    }

    /// Random bytes (with a plausible magic or none) for every parser.
    #[test]
    fn random_files_never_panic(
        prefix in 0usize..4,
        body in proptest::collection::vec(any::<u8>(), 0..600),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let magic: &[u8] = match prefix {
            0 => b"",
            1 => b"NRRD0004\n",
            2 => b"# vtk DataFile Version 3.0\nx\nBINARY\n",
            _ => &[0x5c, 1, 0, 0],
        };
        let mut bytes = magic.to_vec();
        bytes.extend_from_slice(&body);
        for (name, opener) in [
            ("r.nrrd", formats::open_nrrd as fn(&Path) -> _),
            ("r.nii", formats::open_nifti),
            ("r.vtk", formats::open_vtk),
        ] {
            let p = dir.path().join(name);
            std::fs::write(&p, &bytes).unwrap();
            exercise(opener, &p);
            let pg = dir.path().join(format!("{name}.gz"));
            std::fs::write(&pg, gz(&bytes)).unwrap();
            exercise(opener, &pg);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Gzip: every member's CRC-32 and ISIZE are checked, whichever path the gzip data comes through.

/// One gzip member per part, concatenated (a multi-member gzip file, as `cat a.gz b.gz` makes).
fn gz_members(parts: &[&[u8]]) -> Vec<u8> {
    parts.iter().flat_map(|p| gz(p)).collect()
}

/// What is done to a gzip file's last member (or appended after it).
#[derive(Clone, Copy, Debug)]
enum Damage {
    /// A flipped bit in the CRC-32 of the last member.
    Crc,
    /// A wrong ISIZE (uncompressed length mod 2^32) in the last member.
    Isize,
    /// The last `n` bytes of the 8-byte trailer cut off.
    Cut(usize),
    /// Bytes after the last member that are neither a member nor zero padding.
    Garbage,
}

impl Damage {
    const ALL: [Damage; 11] = [
        Damage::Crc,
        Damage::Isize,
        Damage::Cut(1),
        Damage::Cut(2),
        Damage::Cut(3),
        Damage::Cut(4),
        Damage::Cut(5),
        Damage::Cut(6),
        Damage::Cut(7),
        Damage::Cut(8),
        Damage::Garbage,
    ];

    fn apply(self, mut gz: Vec<u8>) -> Vec<u8> {
        let n = gz.len();
        match self {
            Damage::Crc => gz[n - 8] ^= 0x01,
            Damage::Isize => gz[n - 4] = gz[n - 4].wrapping_add(1),
            Damage::Cut(k) => gz.truncate(n - k),
            Damage::Garbage => gz.extend_from_slice(b"garbage!"),
        }
        gz
    }

    /// A word the error message must contain.
    fn says(self) -> &'static str {
        match self {
            Damage::Crc => "CRC-32",
            Damage::Isize => "ISIZE",
            Damage::Cut(_) => "trailer",
            Damage::Garbage => "not a gzip member",
        }
    }
}

/// A 2×3×4 i16 volume: its values, their little-endian bytes and a NIfTI-1 header for them.
fn gzip_volume() -> (Vec<i16>, Vec<u8>, Vec<u8>) {
    let (nii, vals) = nifti_file(b"n+1\0");
    let data = nii[352..].to_vec();
    (vals, data, nii[..352].to_vec())
}

const NRRD_GZ_HEAD: &str =
    "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 3 4\nendian: little\nencoding: gzip\n";

/// Writes one input whose voxels (`data`, 48 bytes) go through gzip, with `wrap` applied to the
/// gzip bytes of the file that holds the last slice, and returns (the path to open, the name of
/// the damaged file). `kind` picks the path: NRRD attached, NRRD detached, NRRD per-slice LIST,
/// `.nii.gz`, `.hdr` + `.img.gz`.
fn gzip_input(
    dir: &Path,
    kind: usize,
    data: &[u8],
    header: &[u8],
    wrap: &dyn Fn(Vec<u8>) -> Vec<u8>,
) -> (std::path::PathBuf, &'static str) {
    // Two members for the whole-volume paths, so member boundaries are crossed too.
    let two = |bytes: &[u8]| wrap(gz_members(&[&bytes[..20], &bytes[20..]]));
    match kind {
        0 => {
            let p = dir.join("att.nrrd");
            let mut f = format!("{NRRD_GZ_HEAD}\n").into_bytes();
            f.extend(two(data));
            std::fs::write(&p, f).unwrap();
            (p, "att.nrrd")
        }
        1 => {
            let p = dir.join("det.nhdr");
            std::fs::write(&p, format!("{NRRD_GZ_HEAD}data file: det.raw.gz\n")).unwrap();
            std::fs::write(dir.join("det.raw.gz"), two(data)).unwrap();
            (p, "det.raw.gz")
        }
        2 => {
            let p = dir.join("list.nhdr");
            std::fs::write(
                &p,
                format!("{NRRD_GZ_HEAD}data file: LIST\nz0.gz\nz1.gz\nz2.gz\nz3.gz\n"),
            )
            .unwrap();
            for z in 0..4 {
                let part = gz(&data[z * 12..(z + 1) * 12]);
                let part = if z == 3 { wrap(part) } else { part };
                std::fs::write(dir.join(format!("z{z}.gz")), part).unwrap();
            }
            (p, "z3.gz")
        }
        3 => {
            let p = dir.join("v.nii.gz");
            let mut f = header.to_vec();
            f.extend_from_slice(data);
            std::fs::write(&p, two(&f)).unwrap();
            (p, "v.nii.gz")
        }
        _ => {
            let mut h = header[..348].to_vec();
            h[344..348].copy_from_slice(b"ni1\0");
            h[108..112].copy_from_slice(&0f32.to_le_bytes());
            let p = dir.join("pair.hdr");
            std::fs::write(&p, h).unwrap();
            std::fs::write(dir.join("pair.img.gz"), two(data)).unwrap();
            (p, "pair.img.gz")
        }
    }
}

const GZIP_KINDS: usize = 5;

/// Reads every slice, either in one call or one slice per call; returns the voxels or the error.
fn read_volume(path: &Path, one_call: bool) -> Result<Vec<u8>, String> {
    let mut r = open(path, &OpenOptions::default()).map_err(|e| e.to_string())?;
    if one_call {
        return read_all(r.as_mut()).map_err(|e| e.to_string());
    }
    let sb = r.info().slice_bytes();
    let nz = r.info().grid.dims[2];
    let mut out = vec![0u8; sb * nz];
    for z in 0..nz {
        r.read_slices(z, &mut out[z * sb..(z + 1) * sb])
            .map_err(|e| format!("slice {z}: {e}"))?;
    }
    Ok(out)
}

#[test]
fn gzip_trailers_are_verified_on_every_gzip_path() {
    let (vals, data, header) = gzip_volume();
    let want: Vec<u8> = bytemuck::cast_slice(&vals).to_vec();
    for kind in 0..GZIP_KINDS {
        for one_call in [true, false] {
            // Intact files read, with several members and with zero padding after the last one
            // (which gzip and Python's gzip module accept).
            for pad in [0usize, 7] {
                let dir = tempfile::tempdir().unwrap();
                let padded = move |mut g: Vec<u8>| {
                    g.resize(g.len() + pad, 0);
                    g
                };
                let (p, _) = gzip_input(dir.path(), kind, &data, &header, &padded);
                let got = read_volume(&p, one_call)
                    .unwrap_or_else(|e| panic!("kind {kind} pad {pad}: {e}"));
                assert_eq!(got, want, "kind {kind} pad {pad}");
            }
            for damage in Damage::ALL {
                let dir = tempfile::tempdir().unwrap();
                let (p, bad) = gzip_input(dir.path(), kind, &data, &header, &|g| damage.apply(g));
                let err = read_volume(&p, one_call).expect_err(&format!(
                    "kind {kind} {damage:?} one_call {one_call}: read without error"
                ));
                assert!(
                    err.contains(bad) && err.contains(damage.says()),
                    "kind {kind} {damage:?}: {err:?} lacks {bad:?} or {:?}",
                    damage.says()
                );
                if !one_call {
                    // Found at the end of the stream: the read of the last slice fails.
                    assert!(err.starts_with("slice 3:"), "kind {kind} {damage:?}: {err}");
                }
            }
        }
    }
}

#[test]
fn gzip_members_before_the_last_are_verified_too() {
    let (_, data, header) = gzip_volume();
    for kind in [0, 1, 3, 4] {
        let dir = tempfile::tempdir().unwrap();
        // Flip the CRC of the first of two members.
        let first_bad = |_: Vec<u8>| {
            let mut a = gz(&data_or_file(kind, &data, &header)[..20]);
            let n = a.len();
            a[n - 8] ^= 0x80;
            a.extend(gz(&data_or_file(kind, &data, &header)[20..]));
            a
        };
        let (p, bad) = gzip_input(dir.path(), kind, &data, &header, &first_bad);
        let err = read_volume(&p, true).unwrap_err();
        assert!(
            err.contains(bad) && err.contains("CRC-32"),
            "kind {kind}: {err}"
        );
        assert!(err.contains("member 1"), "kind {kind}: {err}");
    }
}

/// The bytes that a whole-volume gzip path compresses: the NIfTI file for `.nii.gz`, else data.
fn data_or_file(kind: usize, data: &[u8], header: &[u8]) -> Vec<u8> {
    if kind == 3 {
        let mut f = header.to_vec();
        f.extend_from_slice(data);
        f
    } else {
        data.to_vec()
    }
}

#[test]
fn gzip_named_or_declared_files_that_are_not_gzip_are_refused() {
    let (_, data, header) = gzip_volume();
    for kind in 0..GZIP_KINDS {
        let dir = tempfile::tempdir().unwrap();
        // Not compressed at all: the raw bytes where gzip belongs.
        let plain = |_: Vec<u8>| {
            if kind == 2 {
                data[36..].to_vec()
            } else {
                data_or_file(kind, &data, &header)
            }
        };
        let (p, bad) = gzip_input(dir.path(), kind, &data, &header, &plain);
        let err = read_volume(&p, true).unwrap_err();
        assert!(
            err.contains(bad) && err.contains("not gzip") && err.contains("1f 8b"),
            "kind {kind}: {err}"
        );
    }
    // A raw file named .gz (with a sidecar or an explicit layout) is refused, not mapped as if
    // its bytes were voxels.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("v.raw.gz");
    std::fs::write(&p, gz(&data)).unwrap();
    let layout = brickvol_volume::RawLayout::new([2, 3, 4], brickvol_volume::SourceType::I16);
    layout
        .write_sidecar(&dir.path().join("v.raw.gz.json"))
        .unwrap();
    let explicit = OpenOptions {
        raw: Some(layout.clone()),
    };
    for options in [OpenOptions::default(), explicit] {
        let err = open(&p, &options)
            .err()
            .expect("raw .gz opened")
            .to_string();
        assert!(err.contains("v.raw.gz") && err.contains("gunzip"), "{err}");
    }
}

#[test]
fn open_memory_reads_what_open_reads() {
    let dir = tempfile::tempdir().unwrap();
    for s in samples() {
        let p = dir.path().join(s.name);
        std::fs::write(&p, &s.bytes).unwrap();
        let from_file = read_all(open(&p, &OpenOptions::default()).unwrap().as_mut()).unwrap();
        let mut r = brickvol_volume::open_memory(
            Path::new(s.name),
            s.bytes.clone(),
            &OpenOptions::default(),
        )
        .unwrap_or_else(|e| panic!("{}: {e}", s.name));
        assert_eq!(r.info().path, Path::new(s.name));
        assert_eq!(read_all(r.as_mut()).unwrap(), from_file, "{}", s.name);
    }
    // Raw voxels with an explicit layout; no sidecar is looked for.
    let layout = brickvol_volume::RawLayout::parse_sidecar(
        br#"{"dims":[2,1,2],"type":"u16","endian":"big"}"#,
        Path::new("v.raw.json"),
    )
    .unwrap();
    let options = OpenOptions { raw: Some(layout) };
    let mut r = brickvol_volume::open_memory(
        Path::new("v.raw"),
        vec![0, 1, 0, 2, 1, 0, 0xff, 0xff],
        &options,
    )
    .unwrap();
    assert_eq!(
        bytemuck::cast_slice::<u8, u16>(&read_all(r.as_mut()).unwrap()),
        &[1, 2, 256, 65535]
    );
    // Formats that name other files cannot be opened from one buffer.
    let (_, _, header) = gzip_volume();
    let mut pair = header[..348].to_vec();
    pair[344..348].copy_from_slice(b"ni1\0");
    for (name, bytes) in [
        (
            "d.nhdr",
            format!("{NRRD_GZ_HEAD}data file: d.raw.gz\n").into_bytes(),
        ),
        ("p.hdr", pair),
        ("p.img", vec![0; 48]),
    ] {
        let msg = brickvol_volume::open_memory(Path::new(name), bytes, &OpenOptions::default())
            .err()
            .expect(name)
            .to_string();
        assert!(
            msg.contains("in-memory input") && msg.contains(name),
            "{msg}"
        );
    }
    assert!(
        brickvol_volume::open_memory(Path::new("x.bin"), vec![0; 8], &OpenOptions::default())
            .is_err()
    );
}
