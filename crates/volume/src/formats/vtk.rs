//! VTK legacy format (`.vtk`), `DATASET STRUCTURED_POINTS` only: reader and writer.
//!
//! Reader, supported subset:
//! - header `# vtk DataFile Version x.y` (the first 22 bytes compared exactly, as VTK does; a
//!   missing version is a warning, as in VTK), a title line, `ASCII` or `BINARY`.
//! - `DATASET STRUCTURED_POINTS` with `DIMENSIONS nx ny nz` (required), `SPACING` (or the old
//!   `ASPECT_RATIO`; sign dropped) and `ORIGIN`, in any order (defaults: unit spacing, zero
//!   origin); then `POINT_DATA n` (n must equal nx·ny·nz) and the first attribute
//!   `SCALARS name type [numComp]` with one component, optionally followed by `LOOKUP_TABLE name`.
//!   Instead of `SCALARS`, `COLOR_SCALARS name 1` is read as `u8`: VTK's own writer stores
//!   single-component unsigned char arrays that way (bytes in BINARY, `byte / 255` in ASCII).
//!   Keywords are case-insensitive.
//! - types: `unsigned_char`, `char`, `signed_char`, `unsigned_short`, `short`, `unsigned_int`,
//!   `int`, `unsigned_long`, `long` (8 bytes as written on Linux and macOS; a BINARY file too short
//!   for 8 but exactly long enough for 4, as written on Windows, is read as 4-byte with a warning),
//!   `vtktypeint64`, `vtktypeuint64`, `float`, `double`. `bit` is refused.
//! - BINARY data is big-endian, as the format prescribes, and is memory-mapped; ASCII data is
//!   parsed token by token ([`TextReader`]), front to back.
//!
//! Not supported (refused with a message): other datasets (`STRUCTURED_GRID`, `POLYDATA`, …),
//! `CELL_DATA`, `FIELD` data, `VECTORS`, multi-component scalars and RGB(A) `COLOR_SCALARS`. Anything
//! after the scalars (further arrays, `METADATA`) is ignored.
//!
//! Writer: `# vtk DataFile Version 3.0`, BINARY, big-endian `STRUCTURED_POINTS` with one
//! `SCALARS` array (`unsigned_char`, `unsigned_short`, `short` or `float`): the form VTK's own
//! `vtkStructuredPointsWriter` produces and ParaView reads. Slices are byte-swapped as they are
//! written, one at a time.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Result, VolumeError};
use crate::formats::Annotated;
use crate::formats::text::TextReader;
use crate::formats::util::{LineReader, check_text_plausible, fmt_f64, parse_num, starts_with_at};
use crate::grid::{Grid, checked_product};
use crate::input::Input;
use crate::reader::{MappedReader, VolumeReader};
use crate::scalar::{Decoder, Endian, ScalarType, SourceType};
use crate::writer::VolumeWriter;

/// The start of every VTK legacy file's first line.
const MAGIC: &str = "# vtk DataFile Version";
const MAX_LINE: usize = 4096;
/// Lines read before the scalars must have started.
const MAX_HEADER_LINES: usize = 1000;

fn vtk_type(name: &str) -> Option<SourceType> {
    Some(match name.to_ascii_lowercase().as_str() {
        "unsigned_char" => SourceType::U8,
        "char" | "signed_char" => SourceType::I8,
        "unsigned_short" => SourceType::U16,
        "short" => SourceType::I16,
        "unsigned_int" => SourceType::U32,
        "int" => SourceType::I32,
        "unsigned_long" | "vtktypeuint64" => SourceType::U64,
        "long" | "vtktypeint64" | "vtkidtype" => SourceType::I64,
        "float" => SourceType::F32,
        "double" => SourceType::F64,
        _ => return None,
    })
}

fn vtk_type_name(t: ScalarType) -> &'static str {
    match t {
        ScalarType::U8 => "unsigned_char",
        ScalarType::U16 => "unsigned_short",
        ScalarType::I16 => "short",
        ScalarType::F32 => "float",
    }
}

/// What the header says.
#[derive(Debug)]
struct Header {
    binary: bool,
    grid: Grid,
    source: SourceType,
    /// `long`/`unsigned_long`, whose size depends on the writing platform.
    platform_long: bool,
    /// `COLOR_SCALARS` with one component: bytes in BINARY, values in [0, 1] (byte / 255) in ASCII.
    color: bool,
    data_offset: u64,
    /// Warnings about the header (a first line without a version).
    notes: Vec<String>,
}

fn parse_header(input: &Input) -> Result<Header> {
    let path = input.path();
    let mut lines = LineReader::open(input, MAX_LINE)?;
    let first = lines.next_line("VTK")?.unwrap_or_default();
    // VTK's vtkDataReader::ReadHeader compares these 22 bytes at the start of the line, case and
    // spaces included, and only warns when no "major.minor" version follows.
    let Some(version) = first.strip_prefix(MAGIC) else {
        let shown: String = first
            .chars()
            .take(30)
            .map(|c| if c.is_control() { '?' } else { c })
            .collect();
        return Err(VolumeError::format(
            path,
            format!(
                "not a VTK legacy file: the first line must be '# vtk DataFile Version x.y' but \
                 is '{shown}'; XML VTK files (.vti) are not read, convert them to legacy .vtk"
            ),
        ));
    };
    let mut notes = Vec::new();
    let v = version.split_whitespace().next().unwrap_or("");
    let numbered = v
        .split_once('.')
        .is_some_and(|(a, b)| a.parse::<u32>().is_ok() && b.parse::<u32>().is_ok());
    if !numbered {
        let shown: String = version.trim().chars().take(20).collect();
        notes.push(format!(
            "{}: the first line gives no file version ('{shown}' after '{MAGIC}'); reading it \
             like VTK does, as a legacy file of unknown version",
            path.display()
        ));
    }
    let eof = |what: &str| {
        VolumeError::format(
            path,
            format!("the VTK header ends before {what}; the file is truncated"),
        )
    };
    let _title = lines
        .next_line("VTK")?
        .ok_or_else(|| eof("the title line"))?;
    let mode = lines
        .next_line("VTK")?
        .ok_or_else(|| eof("the ASCII/BINARY line"))?;
    let binary = match mode.trim().to_ascii_uppercase().as_str() {
        "BINARY" => true,
        "ASCII" => false,
        other => {
            let shown: String = other.chars().take(30).collect();
            return Err(VolumeError::format(
                path,
                format!("the third line of a VTK file must be ASCII or BINARY, not '{shown}'"),
            ));
        }
    };

    let mut dataset = false;
    let mut dims: Option<[u64; 3]> = None;
    let mut spacing = [1.0f64; 3];
    let mut origin = [0.0f64; 3];
    let mut point_data: Option<u64> = None;
    let three = |args: &[&str], key: &str| -> Result<[f64; 3]> {
        if args.len() < 3 {
            return Err(VolumeError::format(
                path,
                format!("{key} needs three numbers, found {}", args.len()),
            ));
        }
        let mut v = [0.0; 3];
        for (o, a) in v.iter_mut().zip(args) {
            *o = parse_num::<f64>(a, key, path, "give three numbers")?;
        }
        Ok(v)
    };
    let mut count = 0;
    let mut color = false;
    let (source, platform_long) = loop {
        count += 1;
        if count > MAX_HEADER_LINES {
            return Err(VolumeError::format(
                path,
                format!("no SCALARS found in the first {MAX_HEADER_LINES} lines of the VTK header"),
            ));
        }
        let Some(line) = lines.next_line("VTK")? else {
            return Err(eof(if dims.is_none() {
                "DIMENSIONS"
            } else {
                "the SCALARS data"
            }));
        };
        let toks: Vec<&str> = line.split_whitespace().collect();
        let Some(key) = toks.first() else { continue };
        let key = key.to_ascii_uppercase();
        let args = &toks[1..];
        match key.as_str() {
            "DATASET" => {
                let kind = args
                    .first()
                    .map(|s| s.to_ascii_uppercase())
                    .unwrap_or_default();
                if kind != "STRUCTURED_POINTS" {
                    return Err(VolumeError::Unsupported(format!(
                        "{}: VTK dataset '{kind}' is not a volume; brickvol reads DATASET \
                         STRUCTURED_POINTS (uniform image data)",
                        path.display()
                    )));
                }
                dataset = true;
            }
            "DIMENSIONS" => {
                if args.len() < 3 {
                    return Err(VolumeError::format(path, "DIMENSIONS needs three integers"));
                }
                let mut d = [0u64; 3];
                for (o, a) in d.iter_mut().zip(args) {
                    *o = parse_num::<u64>(a, "DIMENSIONS", path, "give three positive integers")?;
                }
                dims = Some(d);
            }
            "SPACING" | "ASPECT_RATIO" => spacing = three(args, &key)?.map(f64::abs),
            "ORIGIN" => origin = three(args, &key)?,
            "POINT_DATA" => {
                let n = args
                    .first()
                    .ok_or_else(|| VolumeError::format(path, "POINT_DATA needs a point count"))?;
                point_data = Some(parse_num::<u64>(
                    n,
                    "POINT_DATA",
                    path,
                    "give the point count",
                )?);
            }
            "SCALARS" => {
                if point_data.is_none() {
                    return Err(VolumeError::format(
                        path,
                        "SCALARS appear before POINT_DATA; brickvol reads point scalars",
                    ));
                }
                if args.len() < 2 {
                    return Err(VolumeError::format(
                        path,
                        "SCALARS needs a name and a type, e.g. 'SCALARS density float 1'",
                    ));
                }
                if args[1].eq_ignore_ascii_case("bit") {
                    return Err(VolumeError::Unsupported(format!(
                        "{}: VTK scalar type 'bit' is not read; write the volume as unsigned_char",
                        path.display()
                    )));
                }
                let t = vtk_type(args[1]).ok_or_else(|| {
                    VolumeError::format(
                        path,
                        format!(
                            "unknown VTK scalar type '{}'; expected unsigned_char, char, \
                             unsigned_short, short, unsigned_int, int, unsigned_long, long, float \
                             or double",
                            args[1]
                        ),
                    )
                })?;
                let platform_long = matches!(
                    args[1].to_ascii_lowercase().as_str(),
                    "long" | "unsigned_long"
                );
                if let Some(nc) = args.get(2) {
                    let nc = parse_num::<u32>(nc, "SCALARS", path, "numComp is an integer")?;
                    if nc != 1 {
                        return Err(VolumeError::Unsupported(format!(
                            "{}: SCALARS with {nc} components; brickvol reads one scalar per \
                             voxel: extract one component first",
                            path.display()
                        )));
                    }
                }
                break (t, platform_long);
            }
            "COLOR_SCALARS" => {
                if point_data.is_none() {
                    return Err(VolumeError::format(
                        path,
                        "COLOR_SCALARS appear before POINT_DATA; brickvol reads point scalars",
                    ));
                }
                let nc = args.get(1).ok_or_else(|| {
                    VolumeError::format(path, "COLOR_SCALARS needs a name and a component count")
                })?;
                let nc = parse_num::<u32>(nc, "COLOR_SCALARS", path, "give the component count")?;
                if nc != 1 {
                    return Err(VolumeError::Unsupported(format!(
                        "{}: COLOR_SCALARS with {nc} components (RGB/RGBA colour); brickvol reads \
                         one scalar per voxel: convert the colours to one channel first",
                        path.display()
                    )));
                }
                color = true;
                break (SourceType::U8, false);
            }
            "CELL_DATA" | "FIELD" | "VECTORS" | "NORMALS" | "TENSORS" | "TEXTURE_COORDINATES" => {
                return Err(VolumeError::Unsupported(format!(
                    "{}: VTK {key} is not read; brickvol reads POINT_DATA followed by one \
                     single-component SCALARS array",
                    path.display()
                )));
            }
            other => {
                let shown: String = other.chars().take(30).collect();
                return Err(VolumeError::format(
                    path,
                    format!("unexpected VTK keyword '{shown}' in a STRUCTURED_POINTS header"),
                ));
            }
        }
    };
    if !dataset {
        return Err(VolumeError::format(
            path,
            "the VTK header has no 'DATASET STRUCTURED_POINTS' line",
        ));
    }
    let dims = dims.ok_or_else(|| VolumeError::format(path, "the VTK header has no DIMENSIONS"))?;
    let ctx = path.display().to_string();
    let n = checked_product(&dims, &ctx)?;
    let points = point_data.unwrap_or(n);
    if points != n {
        return Err(VolumeError::format(
            path,
            format!("POINT_DATA {points} does not match DIMENSIONS {dims:?} ({n} points)"),
        ));
    }
    let mut udims = [1usize; 3];
    for (u, d) in udims.iter_mut().zip(dims) {
        *u = usize::try_from(d).map_err(|_| VolumeError::Size {
            context: ctx.clone(),
            message: format!("dimension {d} does not fit in memory indices"),
        })?;
    }
    let grid = Grid {
        dims: udims,
        spacing,
        origin,
    };
    grid.validate(&ctx)?;
    // An optional LOOKUP_TABLE line; the data starts after it, or right here without it.
    let mut data_offset = lines.pos();
    if !color && starts_with_at(input, data_offset, b"lookup_table")? {
        lines.next_line("VTK")?;
        data_offset = lines.pos();
    }
    Ok(Header {
        binary,
        grid,
        source,
        platform_long,
        color,
        data_offset,
        notes,
    })
}

/// Opens a VTK legacy STRUCTURED_POINTS file.
pub fn open(path: &Path) -> Result<Box<dyn VolumeReader>> {
    open_input(&Input::File(path.into()))
}

pub(crate) fn open_input(input: &Input) -> Result<Box<dyn VolumeReader>> {
    let path = input.path();
    let h = parse_header(input)?;
    let mut notes = h.notes.clone();
    if !h.binary {
        let n = h.grid.checked_voxels(&path.display().to_string())?;
        check_text_plausible(input, h.data_offset, n)?;
        let text = input.open_at(h.data_offset)?;
        let mut reader = TextReader::new(path, h.grid, text, h.source, "vtk")?;
        if h.color {
            reader = reader.unit_to_byte();
        }
        return Ok(Annotated::wrap(Box::new(reader), notes));
    }
    let mut source = h.source;
    if h.platform_long {
        let n = h.grid.checked_voxels(&path.display().to_string())?;
        let have = input.len()?.saturating_sub(h.data_offset);
        if have < n.saturating_mul(8) && have >= n.saturating_mul(4) {
            source = if source == SourceType::U64 {
                SourceType::U32
            } else {
                SourceType::I32
            };
            notes.push(format!(
                "{}: the data is too short for 8-byte longs; reading 4-byte longs (as written on \
                 Windows)",
                path.display()
            ));
        }
    }
    let reader = MappedReader::from_input(
        input,
        h.grid,
        h.data_offset,
        Decoder::new(source, Endian::Big),
        "vtk",
    )?;
    Ok(Annotated::wrap(Box::new(reader), notes))
}

/// Streams a BINARY (big-endian) STRUCTURED_POINTS file.
struct VtkWriter {
    path: PathBuf,
    out: BufWriter<File>,
    elem: usize,
    slice_bytes: usize,
    slices_left: usize,
    scratch: Vec<u8>,
}

/// Writes the header and returns a writer for the voxels.
pub fn create(path: &Path, grid: Grid, scalar: ScalarType) -> Result<Box<dyn VolumeWriter>> {
    let ctx = path.display().to_string();
    grid.validate(&ctx)?;
    let points = grid.checked_voxels(&ctx)?;
    let file = File::create(path).map_err(|e| VolumeError::io(path, e))?;
    let mut out = BufWriter::with_capacity(1 << 20, file);
    let [sx, sy, sz] = grid.spacing.map(fmt_f64);
    let [ox, oy, oz] = grid.origin.map(fmt_f64);
    let header = format!(
        "# vtk DataFile Version 3.0\nbrickvol volume\nBINARY\nDATASET STRUCTURED_POINTS\n\
         DIMENSIONS {} {} {}\nSPACING {sx} {sy} {sz}\nORIGIN {ox} {oy} {oz}\nPOINT_DATA {points}\n\
         SCALARS scalars {} 1\nLOOKUP_TABLE default\n",
        grid.dims[0],
        grid.dims[1],
        grid.dims[2],
        vtk_type_name(scalar)
    );
    out.write_all(header.as_bytes())
        .map_err(|e| VolumeError::io(path, e))?;
    Ok(Box::new(VtkWriter {
        path: path.into(),
        out,
        elem: scalar.size(),
        slice_bytes: grid.slice_voxels() * scalar.size(),
        slices_left: grid.dims[2],
        scratch: Vec::new(),
    }))
}

impl VolumeWriter for VtkWriter {
    fn write_slices(&mut self, data: &[u8]) -> Result<()> {
        if !data.len().is_multiple_of(self.slice_bytes)
            || data.len() / self.slice_bytes > self.slices_left
        {
            return Err(VolumeError::Invalid(format!(
                "{}: {} bytes is not a whole number of slices within the volume",
                self.path.display(),
                data.len()
            )));
        }
        self.slices_left -= data.len() / self.slice_bytes;
        for slice in data.chunks(self.slice_bytes) {
            if self.elem == 1 {
                self.out
                    .write_all(slice)
                    .map_err(|e| VolumeError::io(&self.path, e))?;
                continue;
            }
            self.scratch.clear();
            self.scratch.extend_from_slice(slice);
            // In-memory voxels are little-endian (the crate requires a little-endian host).
            for v in self.scratch.chunks_exact_mut(self.elem) {
                v.reverse();
            }
            self.out
                .write_all(&self.scratch)
                .map_err(|e| VolumeError::io(&self.path, e))?;
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<()> {
        if self.slices_left != 0 {
            return Err(VolumeError::Invalid(format!(
                "{}: {} slices were never written",
                self.path.display(),
                self.slices_left
            )));
        }
        let path = self.path.clone();
        self.out
            .write_all(b"\n")
            .and_then(|_| self.out.flush())
            .map_err(|e| VolumeError::io(&path, e))?;
        self.out
            .get_ref()
            .sync_all()
            .map_err(|e| VolumeError::io(&path, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reader::read_all;

    fn write(path: &Path, header: &str, data: &[u8]) {
        let mut f = header.as_bytes().to_vec();
        f.extend_from_slice(data);
        std::fs::write(path, f).unwrap();
    }

    const HEAD: &str = "# vtk DataFile Version 3.0\ntest\n";

    /// The first line must start with `# vtk DataFile Version` exactly, as VTK's
    /// vtkDataReader::ReadHeader requires (it compares those 22 bytes, case-sensitively); a
    /// missing version number is a warning there and here.
    #[test]
    fn the_magic_line_is_compared_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.vtk");
        let rest = "title\nASCII\nDATASET STRUCTURED_POINTS\nDIMENSIONS 2 1 1\nPOINT_DATA 2\n\
                    SCALARS v short 1\nLOOKUP_TABLE default\n1 2\n";
        for first in [
            "# vtk DataFlie Version 3.0",
            "# vkt DataFile Version 3.0",
            "# vtk DataFile Verison 3.0",
            "# vtk datafile version 3.0",
            "# VTK DataFile Version 3.0",
            " # vtk DataFile Version 3.0",
            "#vtk DataFile Version 3.0",
            "# vtk DataFile",
            "# vtk DataFileVersion 3.0",
            "",
        ] {
            write(&p, &format!("{first}\n{rest}"), &[]);
            let msg = open(&p).err().expect(first).to_string();
            assert!(
                msg.contains("not a VTK legacy file") && msg.contains("m.vtk"),
                "{first:?}: {msg}"
            );
        }
        for (first, warns) in [
            ("# vtk DataFile Version 3.0", false),
            ("# vtk DataFile Version 2.0", false),
            ("# vtk DataFile Version 5.1 ", false),
            ("# vtk DataFile Version 4.2\r", false),
            ("# vtk DataFile Version", true),
            ("# vtk DataFile Version x", true),
        ] {
            write(&p, &format!("{first}\n{rest}"), &[]);
            let mut r = open(&p).unwrap_or_else(|e| panic!("{first:?}: {e}"));
            assert_eq!(read_all(r.as_mut()).unwrap(), [1, 0, 2, 0], "{first:?}");
            let w = r.warnings();
            assert_eq!(!w.is_empty(), warns, "{first:?}: {w:?}");
            if warns {
                assert!(w[0].contains("version"), "{w:?}");
            }
        }
    }

    #[test]
    fn binary_big_endian_reads() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("b.vtk");
        let vals: Vec<i16> = (0..24).map(|v| v * 50 - 600).collect();
        let data: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
        write(
            &p,
            &format!(
                "{HEAD}BINARY\r\nDATASET STRUCTURED_POINTS\r\nORIGIN 1 2 3\r\nspacing 0.5 -1 2\r\n\
                 DIMENSIONS 2 3 4\r\nPOINT_DATA 24\r\nSCALARS ct short\r\nLOOKUP_TABLE default\r\n"
            ),
            &data,
        );
        let mut r = open(&p).unwrap();
        let info = r.info().clone();
        assert_eq!(info.format, "vtk");
        assert_eq!(info.grid.dims, [2, 3, 4]);
        assert_eq!(info.grid.spacing, [0.5, 1.0, 2.0]);
        assert_eq!(info.grid.origin, [1.0, 2.0, 3.0]);
        let mut s = vec![0u8; 12];
        r.read_slices(3, &mut s).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, i16>(&s), &vals[18..]);
        let all = read_all(r.as_mut()).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, i16>(&all), &vals[..]);
    }

    #[test]
    fn binary_without_lookup_table_and_windows_longs() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("n.vtk");
        // Data that happens to start with text-like bytes must not be taken for a keyword.
        write(
            &p,
            &format!(
                "{HEAD}BINARY\nDATASET STRUCTURED_POINTS\nDIMENSIONS 4 1 1\nPOINT_DATA 4\n\
                 SCALARS v unsigned_char 1\n"
            ),
            b"LOOK",
        );
        let mut r = open(&p).unwrap();
        assert_eq!(read_all(r.as_mut()).unwrap(), b"LOOK");

        let vals = [-1i32, 7, 1 << 30];
        let data: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
        write(
            &p,
            &format!(
                "{HEAD}BINARY\nDATASET STRUCTURED_POINTS\nDIMENSIONS 3 1 1\nPOINT_DATA 3\n\
                 SCALARS v long 1\nLOOKUP_TABLE default\n"
            ),
            &data,
        );
        let mut r = open(&p).unwrap();
        assert_eq!(r.warnings().len(), 1);
        let all = read_all(r.as_mut()).unwrap();
        assert_eq!(
            bytemuck::cast_slice::<u8, f32>(&all),
            &[-1.0, 7.0, (1 << 30) as f32]
        );
    }

    #[test]
    fn ascii_reads_every_type() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.vtk");
        for (t, text, want) in [
            ("unsigned_char", "0 255\n7", vec![0.0, 255.0, 7.0]),
            ("char", "-128 127 0", vec![-128.0, 127.0, 0.0]),
            ("unsigned_short", "65535 1 2", vec![65535.0, 1.0, 2.0]),
            ("short", "-32768 1 2", vec![-32768.0, 1.0, 2.0]),
            ("unsigned_int", "4000000000 1 2", vec![4e9, 1.0, 2.0]),
            ("int", "-5 1 2", vec![-5.0, 1.0, 2.0]),
            ("unsigned_long", "5 1 2", vec![5.0, 1.0, 2.0]),
            ("long", "-5 1 2", vec![-5.0, 1.0, 2.0]),
            ("float", "0.5 1e-3 -2", vec![0.5, 1e-3f32 as f64, -2.0]),
            ("double", "0.25\n\n1 2", vec![0.25, 1.0, 2.0]),
        ] {
            write(
                &p,
                &format!(
                    "{HEAD}ASCII\nDATASET STRUCTURED_POINTS\nDIMENSIONS 3 1 1\nSPACING 1 1 1\n\
                     ORIGIN 0 0 0\nPOINT_DATA 3\nSCALARS s {t} 1\nLOOKUP_TABLE default\n{text}\n"
                ),
                b"",
            );
            let mut r = open(&p).unwrap();
            let all = read_all(r.as_mut()).unwrap();
            let got: Vec<f64> = crate::with_scalar!(r.info().scalar, T => {
                bytemuck::cast_slice::<u8, T>(&all).iter().map(|v| crate::Scalar::to_f64(*v)).collect()
            });
            assert_eq!(got, want, "{t}");
        }
    }

    #[test]
    fn color_scalars_as_vtk_writes_unsigned_char() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.vtk");
        let head = "DATASET STRUCTURED_POINTS\nDIMENSIONS 4 1 1\nPOINT_DATA 4\nCOLOR_SCALARS v 1\n";
        write(&p, &format!("{HEAD}BINARY\n{head}"), &[0, 1, 128, 255]);
        let mut r = open(&p).unwrap();
        assert_eq!(r.info().scalar, ScalarType::U8);
        assert_eq!(read_all(r.as_mut()).unwrap(), [0, 1, 128, 255]);
        // VTK's ASCII form: byte / 255 with six significant digits.
        write(
            &p,
            &format!("{HEAD}ASCII\n{head}"),
            b"0 0.00392157 \n0.501961 1 \n",
        );
        let mut r = open(&p).unwrap();
        assert_eq!(read_all(r.as_mut()).unwrap(), [0, 1, 128, 255]);
        write(&p, &format!("{HEAD}ASCII\n{head}"), b"0 0.5 1.5 1\n");
        let mut r = open(&p).unwrap();
        let msg = read_all(r.as_mut()).unwrap_err().to_string();
        assert!(msg.contains("'1.5'"), "{msg}");
        let rgb = head.replace("v 1", "v 3");
        write(&p, &format!("{HEAD}BINARY\n{rgb}"), &[0; 12]);
        let msg = open(&p).err().unwrap().to_string();
        assert!(msg.contains("RGB"), "{msg}");
    }

    #[test]
    fn writer_round_trips_and_header_is_canonical() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.vtk");
        let grid = Grid::new([3, 2, 2])
            .with_spacing([0.5, 1.0, 2.5])
            .with_origin([-1.0, 0.0, 3.25]);
        let vals: Vec<f32> = (0..12).map(|v| v as f32 / 3.0).collect();
        let mut w = create(&p, grid, ScalarType::F32).unwrap();
        w.write_slices(bytemuck::cast_slice(&vals[..6])).unwrap();
        w.write_slices(bytemuck::cast_slice(&vals[6..])).unwrap();
        w.finish().unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let text = String::from_utf8_lossy(&bytes);
        assert!(text.starts_with(
            "# vtk DataFile Version 3.0\nbrickvol volume\nBINARY\nDATASET STRUCTURED_POINTS\n\
             DIMENSIONS 3 2 2\nSPACING 0.5 1 2.5\nORIGIN -1 0 3.25\nPOINT_DATA 12\n\
             SCALARS scalars float 1\nLOOKUP_TABLE default\n"
        ));
        assert_eq!(bytes.last(), Some(&b'\n'));
        let mut r = open(&p).unwrap();
        assert_eq!(r.info().grid, grid);
        let all = read_all(r.as_mut()).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, f32>(&all), &vals[..]);
        // Too many or partial slices are refused.
        let mut w = create(&p, grid, ScalarType::U8).unwrap();
        assert!(w.write_slices(&[0; 5]).is_err());
        w.write_slices(&[0; 6]).unwrap();
        assert!(w.finish().is_err());
    }

    #[test]
    fn bad_headers_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.vtk");
        let sp = "DATASET STRUCTURED_POINTS\n";
        let cases: Vec<(String, Vec<u8>, &str)> = vec![
            (String::new(), vec![], "not a VTK legacy"),
            (
                "<?xml version=\"1.0\"?>\n".into(),
                vec![],
                "not a VTK legacy",
            ),
            (HEAD.to_string(), vec![], "ASCII/BINARY"),
            (format!("{HEAD}TEXT\n"), vec![], "ASCII or BINARY"),
            (
                format!("{HEAD}BINARY\nDATASET POLYDATA\n"),
                vec![],
                "POLYDATA",
            ),
            (
                format!("{HEAD}BINARY\n{sp}DIMENSIONS 2 2\n"),
                vec![],
                "three integers",
            ),
            (
                format!("{HEAD}BINARY\n{sp}DIMENSIONS 2 2 x\n"),
                vec![],
                "'x'",
            ),
            (
                format!("{HEAD}BINARY\n{sp}DIMENSIONS 2 2 2\n"),
                vec![],
                "truncated",
            ),
            (
                format!("{HEAD}BINARY\n{sp}DIMENSIONS 2 2 2\nPOINT_DATA 9\nSCALARS a float\n"),
                vec![0; 36],
                "does not match",
            ),
            (
                format!("{HEAD}BINARY\n{sp}DIMENSIONS 2 2 2\nPOINT_DATA 8\nSCALARS a complex\n"),
                vec![],
                "unknown VTK scalar type",
            ),
            (
                format!("{HEAD}BINARY\n{sp}DIMENSIONS 2 2 2\nPOINT_DATA 8\nSCALARS a float 3\n"),
                vec![],
                "3 components",
            ),
            (
                format!("{HEAD}BINARY\n{sp}DIMENSIONS 2 2 2\nCELL_DATA 1\n"),
                vec![],
                "CELL_DATA",
            ),
            (
                format!(
                    "{HEAD}BINARY\n{sp}DIMENSIONS 2 2 2\nPOINT_DATA 8\nSCALARS a float\nLOOKUP_TABLE default\n"
                ),
                vec![0; 31],
                "truncated",
            ),
            (
                format!(
                    "{HEAD}BINARY\n{sp}DIMENSIONS 4294967296 4294967296 4294967296\nPOINT_DATA 8\nSCALARS a float\n"
                ),
                vec![],
                "overflows",
            ),
            (
                format!("{HEAD}BINARY\n{sp}DIMENSIONS 2 0 2\nPOINT_DATA 0\nSCALARS a float\n"),
                vec![],
                "zero",
            ),
            (
                format!(
                    "{HEAD}ASCII\n{sp}DIMENSIONS 2 2 2\nPOINT_DATA 8\nSCALARS a short\n1 2 3{}\n",
                    " ".repeat(20)
                ),
                vec![],
                "ends after 3 of the 8",
            ),
            (
                format!(
                    "{HEAD}ASCII\n{sp}DIMENSIONS 2 2 2\nPOINT_DATA 8\nSCALARS a short\n1 2 3\n"
                ),
                vec![],
                "announces 8 text values",
            ),
            (
                format!("{HEAD}ASCII\n{sp}DIMENSIONS 2 2 2\nPOINT_DATA 8\nSCALARS a bit\n"),
                vec![],
                "bit",
            ),
            (format!("{HEAD}ASCII\n{sp}WHATEVER 1\n"), vec![], "WHATEVER"),
            (
                format!("{HEAD}ASCII\nDIMENSIONS 1 1 1\nPOINT_DATA 1\nSCALARS a float\n1\n"),
                vec![],
                "DATASET",
            ),
        ];
        for (header, data, want) in cases {
            write(&p, &header, &data);
            let result = open(&p).and_then(|mut r| read_all(r.as_mut()).map(|_| ()));
            let msg = result.expect_err(&header).to_string();
            assert!(
                msg.contains(want),
                "header {header:?}: {msg:?} lacks {want:?}"
            );
            assert!(msg.contains("bad.vtk"), "{msg}");
        }
    }
}
