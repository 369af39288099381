//! NRRD ("nearly raw raster data", teem), reader and writer.
//!
//! Reader, supported subset:
//! - magic `NRRD0001` … `NRRD0005`; comments (`#`) and key/value pairs (`key:=value`) are skipped.
//! - attached headers (`.nrrd`, data after the blank line) and detached headers (`.nhdr`, or any
//!   header with `data file:`): a single data file, `data file: LIST [subdim]` (file names on the
//!   following lines) or `data file: FORMAT MIN MAX STEP [subdim]` (one `%d`-style conversion,
//!   e.g. `slice%03d.raw 1 120 1`), as long as every file holds whole z-slices.
//! - `type`: every NRRD scalar type name (`block` is rejected); `dimension` 1–3, or 4 and more
//!   when all axes beyond three have size 1 (e.g. a leading size-1 component axis), which are
//!   dropped; `sizes`; `endian` (required for multi-byte types with binary encodings).
//! - `encoding`: `raw` (memory-mapped), `gzip`/`gz` (streamed; every member's CRC-32 and ISIZE
//!   are verified, so the read of the last slice fails on damaged data), `ascii`/`text`/`txt`
//!   (parsed token by token). `hex`, `bzip2`/`bz2` and `zrl` are refused with a hint to convert.
//! - geometry: `space directions` (per axis, `none` for non-spatial axes; the spacing of an axis
//!   is the length of its vector, so rotations and flips are dropped), else `spacings` (sign
//!   dropped, `nan` = 1), else unit spacing; `space origin`, else `axis mins`, else zero.
//!   `kinds`, `centers` and other fields are accepted and ignored.
//! - orientation: with a `space` that names patient axes (RAS, LAS, LPS, with or without `-time`),
//!   the `space directions` of the three spatial axes, reduced to the nearest axis codes
//!   ([`Orientation::from_directions`]); other spaces (`scanner-xyz`, `3D-right-handed`): unknown.
//! - `line skip` (lines of the data file, before decompression) and `byte skip` (for gzip, bytes
//!   of the decompressed stream; `-1` with raw means "the data is the last bytes of the file").
//!
//! Writer: attached header (`NRRD0004`), `raw` encoding, little endian, `space: 3D-right-handed`
//! with diagonal `space directions` (or, for a volume of known orientation, `space:
//! left-posterior-superior` with each axis's spacing signed towards its direction, which this
//! reader reads back as the same orientation) and `space origin`: the form ITK, 3D Slicer and teem
//! read. Voxels stream out through [`RawWriter`] right after the header.

use std::fs::File;
use std::io::Write;
use std::path::Path;

use crate::error::{Result, VolumeError};
use crate::formats::Annotated;
use crate::formats::gzip::GzipReader;
use crate::formats::text::TextReader;
use crate::formats::util::{
    LineReader, check_gzip_plausible, check_text_plausible, fmt_f64, parse_num, skip_bytes,
    skip_lines,
};
use crate::grid::{Grid, checked_product};
use crate::input::Input;
use crate::orientation::Orientation;
use crate::reader::{MappedReader, StreamReader, VolumeInfo, VolumeReader, check_request};
use crate::scalar::{Decoder, Endian, ScalarType, SourceType};
use crate::writer::{RawWriter, VolumeWriter};

/// Longest header line read (a `LIST` of data files has one name per line).
const MAX_LINE: usize = 64 * 1024;
/// Most header bytes read before giving up (a header is text; a `LIST` of 10^5 names fits).
const MAX_HEADER: u64 = 64 << 20;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Encoding {
    Raw,
    Gzip,
    Ascii,
}

#[derive(Clone, Debug)]
enum DataFile {
    Single(String),
    List {
        names: Vec<String>,
        subdim: Option<usize>,
    },
    Pattern {
        format: String,
        min: i64,
        max: i64,
        step: i64,
        subdim: Option<usize>,
    },
}

#[derive(Debug, Default)]
struct Header {
    source: Option<SourceType>,
    dimension: Option<usize>,
    sizes: Option<Vec<u64>>,
    endian: Option<Endian>,
    encoding: Option<Encoding>,
    spacings: Option<Vec<f64>>,
    directions: Option<Vec<Option<Vec<f64>>>>,
    origin: Option<Vec<f64>>,
    /// `space`, when it names patient axes (RAS, LAS, LPS).
    space: Option<Orientation>,
    axis_mins: Option<Vec<f64>>,
    byte_skip: i64,
    line_skip: u64,
    data_file: Option<DataFile>,
    /// Byte offset just past the header (attached data starts here).
    header_end: u64,
    /// Whether the header ended with a blank line (rather than end of file).
    blank_line: bool,
}

fn nrrd_type(name: &str) -> Option<SourceType> {
    let n = name.trim().to_ascii_lowercase();
    let n = n.split_whitespace().collect::<Vec<_>>().join(" ");
    Some(match n.as_str() {
        "signed char" | "int8" | "int8_t" | "char" => SourceType::I8,
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => SourceType::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => {
            SourceType::I16
        }
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => {
            SourceType::U16
        }
        "int" | "signed int" | "int32" | "int32_t" => SourceType::I32,
        "uint" | "unsigned int" | "uint32" | "uint32_t" => SourceType::U32,
        "longlong"
        | "long long"
        | "long long int"
        | "signed long long"
        | "signed long long int"
        | "int64"
        | "int64_t" => SourceType::I64,
        "ulonglong" | "unsigned long long" | "unsigned long long int" | "uint64" | "uint64_t" => {
            SourceType::U64
        }
        "float" => SourceType::F32,
        "double" => SourceType::F64,
        _ => return None,
    })
}

fn nrrd_type_name(t: ScalarType) -> &'static str {
    match t {
        ScalarType::U8 => "uint8",
        ScalarType::U16 => "uint16",
        ScalarType::I16 => "int16",
        ScalarType::F32 => "float",
    }
}

/// Parses `(1,0,0) none (0,2.5,0)`: one entry per axis, `None` for `none`.
fn parse_vectors(text: &str, field: &str, path: &Path) -> Result<Vec<Option<Vec<f64>>>> {
    let bad = |why: String| {
        VolumeError::format(
            path,
            format!(
                "field '{field}': {why}; expected vectors like (1,0,0) (0,1,0) (0,0,1), or 'none' \
                 for a non-spatial axis"
            ),
        )
    };
    let mut out = Vec::new();
    let mut rest = text.trim();
    while !rest.is_empty() {
        if let Some(after) = rest.strip_prefix('(') {
            let close = after
                .find(')')
                .ok_or_else(|| bad("a '(' has no matching ')'".into()))?;
            let inner = &after[..close];
            let v = inner
                .split(',')
                .map(|t| t.trim().parse::<f64>())
                .collect::<std::result::Result<Vec<f64>, _>>()
                .map_err(|_| bad(format!("'({inner})' is not a vector of numbers")))?;
            out.push(Some(v));
            rest = after[close + 1..].trim_start();
        } else if rest
            .get(..4)
            .is_some_and(|w| w.eq_ignore_ascii_case("none"))
        {
            out.push(None);
            rest = rest[4..].trim_start();
        } else {
            let tok: String = rest.chars().take(20).collect();
            return Err(bad(format!("unexpected '{tok}'")));
        }
    }
    Ok(out)
}

/// The patient axes a NRRD `space` names (`right-anterior-superior` or `RAS`, `LAS`, `LPS`, with or
/// without `-time`); `None` for spaces without anatomy (`scanner-xyz`, `3D-right-handed`, …).
fn patient_space(value: &str) -> Option<Orientation> {
    let v = value.trim().to_ascii_lowercase();
    let v = v.strip_suffix("-time").unwrap_or(&v);
    let code = match v {
        "right-anterior-superior" | "ras" => "RAS",
        "left-anterior-superior" | "las" => "LAS",
        "left-posterior-superior" | "lps" => "LPS",
        _ => return None,
    };
    Orientation::parse(code).ok()
}

fn parse_floats(text: &str, field: &str, path: &Path) -> Result<Vec<f64>> {
    text.split_whitespace()
        .map(|t| {
            if t.eq_ignore_ascii_case("nan") {
                Ok(f64::NAN)
            } else {
                parse_num::<f64>(t, field, path, "give one number (or nan) per axis")
            }
        })
        .collect()
}

fn parse_subdim(tok: Option<&str>, path: &Path) -> Result<Option<usize>> {
    tok.map(|t| parse_num::<usize>(t, "data file", path, "the sub-dimension is an integer"))
        .transpose()
}

fn parse_data_file(value: &str, path: &Path) -> Result<DataFile> {
    let toks: Vec<&str> = value.split_whitespace().collect();
    if toks.is_empty() {
        return Err(VolumeError::format(
            path,
            "field 'data file' is empty; name the file holding the voxels",
        ));
    }
    if toks[0] == "LIST" {
        if toks.len() > 2 {
            return Err(VolumeError::format(
                path,
                "field 'data file: LIST' takes at most one sub-dimension number",
            ));
        }
        return Ok(DataFile::List {
            names: Vec::new(),
            subdim: parse_subdim(toks.get(1).copied(), path)?,
        });
    }
    if toks[0].contains('%') && (4..=5).contains(&toks.len()) {
        let nums: Vec<Option<i64>> = toks[1..4].iter().map(|t| t.parse::<i64>().ok()).collect();
        if let [Some(min), Some(max), Some(step)] = nums[..] {
            return Ok(DataFile::Pattern {
                format: toks[0].to_string(),
                min,
                max,
                step,
                subdim: parse_subdim(toks.get(4).copied(), path)?,
            });
        }
    }
    Ok(DataFile::Single(value.trim().to_string()))
}

fn parse_header(input: &Input) -> Result<Header> {
    let path = input.path();
    let mut lines = LineReader::open(input, MAX_LINE)?;
    let first = lines.next_line("NRRD")?.unwrap_or_default();
    let magic_ok =
        first.len() == 8 && first.starts_with("NRRD000") && first.as_bytes()[7].is_ascii_digit();
    if !magic_ok {
        let shown: String = first
            .chars()
            .take(24)
            .map(|c| if c.is_control() { '?' } else { c })
            .collect();
        return Err(VolumeError::format(
            path,
            format!(
                "not a NRRD file: the first line must be NRRD0001 … NRRD0005 but is '{shown}'; \
                 check the file is a NRRD header"
            ),
        ));
    }
    let mut h = Header::default();
    let mut in_list = false;
    loop {
        if lines.pos() > MAX_HEADER {
            return Err(VolumeError::format(
                path,
                format!("the NRRD header runs past {MAX_HEADER} bytes without a blank line"),
            ));
        }
        let Some(line) = lines.next_line("NRRD")? else {
            break;
        };
        if line.trim().is_empty() {
            h.blank_line = true;
            break;
        }
        if in_list {
            if let Some(DataFile::List { names, .. }) = &mut h.data_file {
                names.push(line.trim().to_string());
            }
            continue;
        }
        if line.starts_with('#') {
            continue;
        }
        let field_at = line.find(": ");
        let kv_at = line.find(":=");
        let (field, value) = match (field_at, kv_at) {
            (Some(f), Some(k)) if k < f => continue,
            (None, Some(_)) => continue,
            (Some(f), _) => (line[..f].trim().to_ascii_lowercase(), line[f + 2..].trim()),
            (None, None) => {
                // "field:" with an empty value is tolerated; anything else is malformed.
                if let Some(f) = line.strip_suffix(':') {
                    (f.trim().to_ascii_lowercase(), "")
                } else {
                    let shown: String = line.chars().take(40).collect();
                    return Err(VolumeError::format(
                        path,
                        format!(
                            "NRRD header line '{shown}' is neither 'field: value', 'key:=value' nor \
                             a comment; if the header should have ended, it lacks its blank line"
                        ),
                    ));
                }
            }
        };
        match field.as_str() {
            "type" => {
                if value.eq_ignore_ascii_case("block") {
                    return Err(VolumeError::Unsupported(format!(
                        "{}: NRRD type 'block' (opaque records) is not a scalar type",
                        path.display()
                    )));
                }
                h.source = Some(nrrd_type(value).ok_or_else(|| {
                    VolumeError::format(
                        path,
                        format!(
                            "unknown NRRD type '{value}'; expected e.g. uchar, short, ushort, int, \
                             float or double"
                        ),
                    )
                })?);
            }
            "dimension" => {
                let d = parse_num::<usize>(value, "dimension", path, "it is the number of axes")?;
                if d == 0 || d > 16 {
                    return Err(VolumeError::format(
                        path,
                        format!("dimension {d} is not between 1 and 16"),
                    ));
                }
                h.dimension = Some(d);
            }
            "sizes" => {
                h.sizes = Some(
                    value
                        .split_whitespace()
                        .map(|t| parse_num::<u64>(t, "sizes", path, "sizes are positive integers"))
                        .collect::<Result<_>>()?,
                );
            }
            "endian" => {
                h.endian = Some(Endian::parse(value).map_err(|_| {
                    VolumeError::format(
                        path,
                        format!("endian '{value}' is neither 'little' nor 'big'"),
                    )
                })?)
            }
            "encoding" => {
                h.encoding = Some(match value.to_ascii_lowercase().as_str() {
                    "raw" => Encoding::Raw,
                    "gzip" | "gz" => Encoding::Gzip,
                    "ascii" | "text" | "txt" => Encoding::Ascii,
                    other => {
                        return Err(VolumeError::Unsupported(format!(
                            "{}: NRRD encoding '{other}' is not supported (raw, gzip and ascii are); \
                             convert with `unu save -f nrrd -e raw -i IN -o OUT.nrrd`",
                            path.display()
                        )));
                    }
                })
            }
            "spacings" => h.spacings = Some(parse_floats(value, "spacings", path)?),
            "axis mins" | "axismins" => h.axis_mins = Some(parse_floats(value, "axis mins", path)?),
            "space directions" => h.directions = Some(parse_vectors(value, &field, path)?),
            "space" => h.space = patient_space(value),
            "space origin" => {
                let v = parse_vectors(value, &field, path)?;
                match v.as_slice() {
                    [Some(o)] => h.origin = Some(o.clone()),
                    _ => {
                        return Err(VolumeError::format(
                            path,
                            "field 'space origin' must be one vector such as (0,0,0)",
                        ));
                    }
                }
            }
            "byte skip" | "byteskip" => {
                let b = parse_num::<i64>(value, "byte skip", path, "it is a byte count or -1")?;
                if b < -1 {
                    return Err(VolumeError::format(
                        path,
                        format!("byte skip {b} is invalid; it is a byte count or -1"),
                    ));
                }
                h.byte_skip = b;
            }
            "line skip" | "lineskip" => {
                h.line_skip = parse_num::<u64>(value, "line skip", path, "it is a line count")?
            }
            "data file" | "datafile" => {
                let df = parse_data_file(value, path)?;
                in_list = matches!(df, DataFile::List { .. });
                h.data_file = Some(df);
            }
            _ => {}
        }
    }
    h.header_end = lines.pos();
    Ok(h)
}

/// Expands `slice%03d.raw` with one integer.
fn format_pattern(fmt: &str, value: i64, path: &Path) -> Result<String> {
    let bad = || {
        VolumeError::format(
            path,
            format!(
                "data file pattern '{fmt}' must hold exactly one integer conversion such as %d or \
                 %03d"
            ),
        )
    };
    let mut out = String::new();
    let mut conversions = 0;
    let mut chars = fmt.chars().peekable();
    while let Some(c) = chars.next() {
        if c != '%' {
            out.push(c);
            continue;
        }
        if chars.peek() == Some(&'%') {
            chars.next();
            out.push('%');
            continue;
        }
        let zero = chars.peek() == Some(&'0');
        if zero {
            chars.next();
        }
        let mut width = 0usize;
        while let Some(d) = chars.peek().and_then(|c| c.to_digit(10)) {
            width = width.saturating_mul(10).saturating_add(d as usize);
            chars.next();
        }
        if width > 64 {
            return Err(bad());
        }
        match chars.next() {
            Some('d' | 'i' | 'u') => {}
            _ => return Err(bad()),
        }
        conversions += 1;
        let digits = value.unsigned_abs().to_string();
        let sign = if value < 0 { "-" } else { "" };
        let len = sign.len() + digits.len();
        let pad = width.saturating_sub(len);
        if zero {
            out.push_str(sign);
            out.extend(std::iter::repeat_n('0', pad));
            out.push_str(&digits);
        } else {
            out.extend(std::iter::repeat_n(' ', pad));
            out.push_str(sign);
            out.push_str(&digits);
        }
    }
    if conversions != 1 {
        return Err(bad());
    }
    Ok(out)
}

/// How to read each data file.
#[derive(Clone)]
struct PieceSpec {
    encoding: Encoding,
    decoder: Decoder,
    line_skip: u64,
    byte_skip: i64,
}

fn open_piece(
    spec: &PieceSpec,
    input: &Input,
    start: u64,
    grid: Grid,
) -> Result<Box<dyn VolumeReader>> {
    let path = input.path();
    let ctx = path.display().to_string();
    let bytes = grid
        .checked_voxels(&ctx)?
        .checked_mul(spec.decoder.source.size() as u64)
        .ok_or_else(|| VolumeError::Size {
            context: ctx.clone(),
            message: format!("{:?} voxels overflow 64 bits of bytes", grid.dims),
        })?;
    match spec.encoding {
        Encoding::Raw => {
            let offset = if spec.byte_skip == -1 {
                // Data is the last `bytes` bytes of the file; line skip is irrelevant then.
                let len = input.len()?;
                len.checked_sub(bytes).ok_or(VolumeError::Truncated {
                    path: path.into(),
                    expected: bytes,
                    actual: len,
                })?
            } else {
                let mut skipped = 0;
                if spec.line_skip > 0 {
                    let mut r = input.open_at(start)?;
                    skipped = skip_lines(&mut r, spec.line_skip, path)?;
                }
                start
                    .checked_add(skipped)
                    .and_then(|o| o.checked_add(spec.byte_skip as u64))
                    .ok_or_else(|| VolumeError::format(path, "byte skip overflows 64 bits"))?
            };
            Ok(Box::new(MappedReader::from_input(
                input,
                grid,
                offset,
                spec.decoder,
                "nrrd",
            )?))
        }
        Encoding::Gzip => {
            if spec.byte_skip < 0 {
                return Err(VolumeError::format(
                    path,
                    "byte skip -1 (data at the end of the file) is only valid with raw encoding; \
                     give the number of decompressed bytes to skip",
                ));
            }
            let skip = spec.byte_skip as u64;
            let compressed = input.len()?.saturating_sub(start);
            check_gzip_plausible(path, compressed, bytes.saturating_add(skip))?;
            let mut r = input.open_at(start)?;
            let skipped = skip_lines(&mut r, spec.line_skip, path)?;
            let mut gz = GzipReader::new(r, start + skipped);
            skip_bytes(&mut gz, skip, path, "byte skip")?;
            Ok(Box::new(StreamReader::new(
                path,
                grid,
                Box::new(gz),
                spec.decoder,
                "nrrd",
            )?))
        }
        Encoding::Ascii => {
            check_text_plausible(input, start, grid.checked_voxels(&ctx)?)?;
            let mut r = input.open_at(start)?;
            skip_lines(&mut r, spec.line_skip, path)?;
            if spec.byte_skip > 0 {
                skip_bytes(&mut r, spec.byte_skip as u64, path, "byte skip")?;
            }
            Ok(Box::new(TextReader::new(
                path,
                grid,
                r,
                spec.decoder.source,
                "nrrd",
            )?))
        }
    }
}

/// Opens a NRRD file (attached or detached header).
pub fn open(path: &Path) -> Result<Box<dyn VolumeReader>> {
    open_input(&Input::File(path.into()))
}

pub(crate) fn open_input(input: &Input) -> Result<Box<dyn VolumeReader>> {
    let path = input.path();
    let h = parse_header(input)?;
    let missing = |field: &str, hint: &str| {
        VolumeError::format(
            path,
            format!("the NRRD header has no '{field}' field; {hint}"),
        )
    };
    let source = h
        .source
        .ok_or_else(|| missing("type", "add e.g. 'type: ushort'"))?;
    let dimension = h
        .dimension
        .ok_or_else(|| missing("dimension", "add e.g. 'dimension: 3'"))?;
    let sizes = h
        .sizes
        .clone()
        .ok_or_else(|| missing("sizes", "add e.g. 'sizes: 256 256 128'"))?;
    let encoding = h
        .encoding
        .ok_or_else(|| missing("encoding", "add e.g. 'encoding: raw'"))?;
    if sizes.len() != dimension {
        return Err(VolumeError::format(
            path,
            format!(
                "'sizes' lists {} numbers but 'dimension' is {dimension}",
                sizes.len()
            ),
        ));
    }
    let ctx = path.display().to_string();
    if sizes.contains(&0) {
        return Err(VolumeError::Size {
            context: ctx,
            message: format!("sizes {sizes:?} contain a zero"),
        });
    }
    checked_product(&sizes, &ctx)?;
    let endian = match (h.endian, encoding, source.size()) {
        (Some(e), _, _) => e,
        (None, Encoding::Ascii, _) | (None, _, 1) => Endian::Little,
        (None, _, _) => {
            return Err(missing(
                "endian",
                "multi-byte binary data needs it: add 'endian: little' (data written on x86 or \
                 ARM) or 'endian: big'",
            ));
        }
    };

    // Map NRRD axes onto x, y, z: drop size-1 axes beyond three (leading first).
    let mut axes: Vec<usize> = (0..dimension).collect();
    while axes.len() > 3 && sizes[axes[0]] == 1 {
        axes.remove(0);
    }
    while axes.len() > 3 && sizes[*axes.last().unwrap_or(&0)] == 1 {
        axes.pop();
    }
    if axes.len() > 3 {
        return Err(VolumeError::Unsupported(format!(
            "{}: {dimension}-dimensional NRRD with sizes {sizes:?}; brickvol reads scalar 3D \
             volumes: extract one component or time point first (e.g. `unu slice -a 0 -p 0`)",
            path.display()
        )));
    }
    let mut dims = [1usize; 3];
    let mut spacing = [1.0f64; 3];
    let mut origin = [0.0f64; 3];
    let check_len = |v: usize, field: &str| -> Result<()> {
        if v != dimension {
            return Err(VolumeError::format(
                path,
                format!("'{field}' has {v} entries but 'dimension' is {dimension}"),
            ));
        }
        Ok(())
    };
    if let Some(d) = &h.directions {
        check_len(d.len(), "space directions")?;
    }
    if let Some(s) = &h.spacings {
        check_len(s.len(), "spacings")?;
    }
    if let Some(m) = &h.axis_mins {
        check_len(m.len(), "axis mins")?;
    }
    for (i, &a) in axes.iter().enumerate() {
        dims[i] = usize::try_from(sizes[a]).map_err(|_| VolumeError::Size {
            context: path.display().to_string(),
            message: format!("size {} does not fit in memory indices", sizes[a]),
        })?;
        let from_dir = h
            .directions
            .as_ref()
            .and_then(|d| d[a].as_ref())
            .map(|v| v.iter().map(|c| c * c).sum::<f64>().sqrt());
        let from_spacings = h
            .spacings
            .as_ref()
            .map(|s| s[a].abs())
            .filter(|s| !s.is_nan());
        spacing[i] = from_dir.or(from_spacings).unwrap_or(1.0);
    }
    if let Some(o) = &h.origin {
        for (i, v) in o.iter().take(3).enumerate() {
            origin[i] = *v;
        }
    } else if let Some(m) = &h.axis_mins {
        for (i, &a) in axes.iter().enumerate() {
            if m[a].is_finite() {
                origin[i] = m[a];
            }
        }
    }
    let grid = Grid {
        dims,
        spacing,
        origin,
    };
    grid.validate(&path.display().to_string())?;
    // The anatomical orientation: the space directions of the three spatial axes in `space`.
    let orientation = match (h.space, &h.directions) {
        (Some(space), Some(d)) => {
            let column = |i: usize| d[axes[i]].as_ref().filter(|v| v.len() == 3);
            match (column(0), column(1), column(2)) {
                (Some(x), Some(y), Some(z)) => {
                    Orientation::from_directions([x, y, z].map(|v| [v[0], v[1], v[2]]), space)
                }
                _ => None,
            }
        }
        _ => None,
    };
    let oriented = |r: Box<dyn VolumeReader>| Annotated::oriented(r, Vec::new(), orientation);
    let spec = PieceSpec {
        encoding,
        decoder: Decoder::new(source, endian),
        line_skip: h.line_skip,
        byte_skip: h.byte_skip,
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let resolve = |name: &str| -> Result<Input> {
        let p = Path::new(name);
        input.sibling(if p.is_absolute() {
            p.into()
        } else {
            dir.join(p)
        })
    };

    let (files, subdim) = match &h.data_file {
        None => {
            if !h.blank_line {
                return Err(VolumeError::format(
                    path,
                    "the NRRD header ends without a blank line and names no 'data file'; a \
                     detached header (.nhdr) needs 'data file: NAME', an attached one a blank \
                     line before the data",
                ));
            }
            return open_piece(&spec, input, h.header_end, grid).map(oriented);
        }
        Some(DataFile::Single(name)) => {
            return open_piece(&spec, &resolve(name)?, 0, grid).map(oriented);
        }
        Some(DataFile::List { names, subdim }) => (
            names
                .iter()
                .map(|n| resolve(n))
                .collect::<Result<Vec<_>>>()?,
            *subdim,
        ),
        Some(DataFile::Pattern {
            format,
            min,
            max,
            step,
            subdim,
        }) => {
            let (min, max, step) = (*min as i128, *max as i128, *step as i128);
            if step == 0 || (max - min).signum() * step.signum() < 0 {
                return Err(VolumeError::format(
                    path,
                    format!(
                        "data file range {min} {max} {step} is empty or endless; the step must \
                         go from min towards max"
                    ),
                ));
            }
            let count = (max - min) / step + 1;
            // Compare with what the sizes need before building any name.
            let need = expected_files(path, &sizes, *subdim)?;
            if count != need as i128 {
                return Err(VolumeError::format(
                    path,
                    format!(
                        "the data file pattern names {count} files but sizes {sizes:?} need {need}"
                    ),
                ));
            }
            let names = (0..count)
                .map(|k| {
                    format_pattern(format, (min + k * step) as i64, path).and_then(|n| resolve(&n))
                })
                .collect::<Result<Vec<_>>>()?;
            (names, *subdim)
        }
    };
    open_multi(path, grid, &sizes, spec, files, subdim).map(oriented)
}

/// Most data files one header may name.
const MAX_FILES: u64 = 1 << 20;

/// How many data files `sizes` split at `subdim` (default: one per slowest-axis position) need.
fn expected_files(path: &Path, sizes: &[u64], subdim: Option<usize>) -> Result<u64> {
    let dimension = sizes.len();
    let subdim = subdim.unwrap_or(dimension.saturating_sub(1));
    if subdim == 0 || subdim > dimension {
        return Err(VolumeError::format(
            path,
            format!("data file sub-dimension {subdim} is not between 1 and {dimension}"),
        ));
    }
    let n = checked_product(&sizes[subdim..], &path.display().to_string())?;
    if n > MAX_FILES {
        return Err(VolumeError::Unsupported(format!(
            "{}: the header splits the data over {n} files; at most {MAX_FILES} are read",
            path.display()
        )));
    }
    Ok(n)
}

fn open_multi(
    path: &Path,
    grid: Grid,
    sizes: &[u64],
    spec: PieceSpec,
    files: Vec<Input>,
    subdim: Option<usize>,
) -> Result<Box<dyn VolumeReader>> {
    let ctx = path.display().to_string();
    let expected_files = expected_files(path, sizes, subdim)?;
    let subdim = subdim.unwrap_or(sizes.len().saturating_sub(1));
    if files.len() as u64 != expected_files {
        return Err(VolumeError::format(
            path,
            format!(
                "the header lists {} data files but sizes {sizes:?} with sub-dimension {subdim} \
                 need {expected_files}",
                files.len()
            ),
        ));
    }
    let per_file = checked_product(&sizes[..subdim], &ctx)?;
    let slice = grid.slice_voxels() as u64;
    if per_file % slice != 0 {
        return Err(VolumeError::Unsupported(format!(
            "{ctx}: each data file holds {per_file} voxels, not whole {}x{} z-slices; brickvol \
             reads multi-file NRRD only when every file holds whole slices",
            grid.dims[0], grid.dims[1]
        )));
    }
    let nz = (per_file / slice) as usize;
    if files.len() == 1 {
        return open_piece(&spec, &files[0], 0, grid);
    }
    // Raw pieces: check every file is there and long enough now, naming the one that is not.
    let piece_bytes = per_file.saturating_mul(spec.decoder.source.size() as u64);
    for f in &files {
        let len = f.len()?;
        let need = match spec.encoding {
            Encoding::Raw if spec.byte_skip >= 0 => {
                piece_bytes.saturating_add(spec.byte_skip as u64)
            }
            Encoding::Raw => piece_bytes,
            _ => 1,
        };
        if len < need {
            return Err(VolumeError::Truncated {
                path: f.path().into(),
                expected: need,
                actual: len,
            });
        }
    }
    let mut piece_grid = grid;
    piece_grid.dims[2] = nz;
    Ok(Box::new(MultiFileReader {
        info: VolumeInfo {
            grid,
            scalar: spec.decoder.stored(),
            source_type: spec.decoder.source,
            format: "nrrd",
            path: path.into(),
            orientation: None,
        },
        files,
        nz,
        piece_grid,
        spec,
        current: None,
        warnings: Vec::new(),
    }))
}

/// A volume split over several data files, each holding `nz` whole slices; one file is open at a
/// time.
struct MultiFileReader {
    info: VolumeInfo,
    files: Vec<Input>,
    nz: usize,
    piece_grid: Grid,
    spec: PieceSpec,
    current: Option<(usize, Box<dyn VolumeReader>)>,
    warnings: Vec<String>,
}

impl VolumeReader for MultiFileReader {
    fn info(&self) -> &VolumeInfo {
        &self.info
    }

    fn read_slices(&mut self, z0: usize, dst: &mut [u8]) -> Result<()> {
        let n = check_request(&self.info, z0, dst)?;
        let sb = self.info.slice_bytes();
        let mut z = z0;
        let mut done = 0;
        while done < n {
            let idx = z / self.nz;
            let local = z % self.nz;
            let count = (self.nz - local).min(n - done);
            if self.current.as_ref().map(|c| c.0) != Some(idx) {
                if let Some((_, old)) = self.current.take() {
                    self.warnings.extend(old.warnings());
                }
                let r = open_piece(&self.spec, &self.files[idx], 0, self.piece_grid)?;
                self.current = Some((idx, r));
            }
            if let Some((_, r)) = self.current.as_mut() {
                r.read_slices(local, &mut dst[done * sb..(done + count) * sb])?;
            }
            done += count;
            z += count;
        }
        Ok(())
    }

    fn warnings(&self) -> Vec<String> {
        let mut w = self.warnings.clone();
        if let Some((_, r)) = &self.current {
            w.extend(r.warnings());
        }
        w
    }
}

/// Writes an attached raw little-endian NRRD header, then streams voxels after it.
pub fn create(
    path: &Path,
    grid: Grid,
    scalar: ScalarType,
    orientation: Option<Orientation>,
) -> Result<Box<dyn VolumeWriter>> {
    grid.validate(&path.display().to_string())?;
    let mut file = File::create(path).map_err(|e| VolumeError::io(path, e))?;
    let [sx, sy, sz] = grid.spacing.map(fmt_f64);
    let [ox, oy, oz] = grid.origin.map(fmt_f64);
    let mut header = String::new();
    header.push_str("NRRD0004\n");
    header.push_str("# Complete NRRD file format specification at:\n");
    header.push_str("# http://teem.sourceforge.net/nrrd/format.html\n");
    header.push_str(&format!("type: {}\n", nrrd_type_name(scalar)));
    header.push_str("dimension: 3\n");
    header.push_str(&format!(
        "sizes: {} {} {}\n",
        grid.dims[0], grid.dims[1], grid.dims[2]
    ));
    match orientation {
        None => {
            header.push_str("space: 3D-right-handed\n");
            header.push_str(&format!(
                "space directions: ({sx},0,0) (0,{sy},0) (0,0,{sz})\n"
            ));
        }
        Some(o) => {
            // Each axis's vector in LPS: its spacing towards its anatomical direction.
            header.push_str("space: left-posterior-superior\n");
            let dirs: Vec<String> = o
                .directions()
                .iter()
                .zip(grid.spacing)
                .map(|(d, s)| {
                    let (axis, sign) = d.lps_axis();
                    let v: [String; 3] = std::array::from_fn(|k| {
                        if k == axis {
                            fmt_f64(sign * s)
                        } else {
                            "0".into()
                        }
                    });
                    format!("({},{},{})", v[0], v[1], v[2])
                })
                .collect();
            header.push_str(&format!("space directions: {}\n", dirs.join(" ")));
        }
    }
    header.push_str("kinds: domain domain domain\n");
    if scalar.size() > 1 {
        header.push_str("endian: little\n");
    }
    header.push_str("encoding: raw\n");
    header.push_str(&format!("space origin: ({ox},{oy},{oz})\n\n"));
    file.write_all(header.as_bytes())
        .map_err(|e| VolumeError::io(path, e))?;
    Ok(Box::new(RawWriter::from_file(path, file, grid, scalar)))
}

/// Just the header lines, for tests and diagnostics.
#[cfg(test)]
fn header_of(path: &Path) -> Header {
    parse_header(&Input::File(path.into())).unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reader::read_all;

    fn write(path: &Path, header: &str, data: &[u8]) {
        let mut f = File::create(path).unwrap();
        f.write_all(header.as_bytes()).unwrap();
        f.write_all(data).unwrap();
    }

    fn gz(data: &[u8]) -> Vec<u8> {
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        e.write_all(data).unwrap();
        e.finish().unwrap()
    }

    fn be_i16(vals: &[i16]) -> Vec<u8> {
        vals.iter().flat_map(|v| v.to_be_bytes()).collect()
    }

    #[test]
    fn attached_raw_big_endian_with_directions() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.nrrd");
        let vals: Vec<i16> = (0..24).map(|v| v * 100 - 1000).collect();
        write(
            &p,
            "NRRD0005\n# comment\ntype: short\ndimension: 3\nspace: left-posterior-superior\n\
             sizes: 2 3 4\nspace directions: (-0.5,0,0) (0,0.5,0) (0,0,2)\nkinds: domain domain \
             domain\nendian: big\nencoding: raw\nspace origin: (10,-20.5,30)\nmy key:=my: value\n\n",
            &be_i16(&vals),
        );
        let mut r = open(&p).unwrap();
        let info = r.info().clone();
        assert_eq!(info.format, "nrrd");
        assert_eq!(info.grid.dims, [2, 3, 4]);
        assert_eq!(info.grid.spacing, [0.5, 0.5, 2.0]);
        assert_eq!(info.grid.origin, [10.0, -20.5, 30.0]);
        assert_eq!(info.scalar, ScalarType::I16);
        // In LPS space, (-0.5, 0, 0) runs to the right.
        assert_eq!(info.orientation.map(|o| o.code()).as_deref(), Some("RPS"));
        let all = read_all(r.as_mut()).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, i16>(&all), &vals[..]);
    }

    #[test]
    fn orientation_needs_a_patient_space() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("o.nrrd");
        let code = |space: &str, dirs: &str| {
            write(
                &p,
                &format!(
                    "NRRD0004\ntype: uchar\ndimension: 4\nsizes: 1 2 2 2\n{space}\
                     space directions: none {dirs}\nencoding: raw\n\n"
                ),
                &[0; 8],
            );
            open(&p).unwrap().info().orientation.map(|o| o.code())
        };
        let sag = "(0,1,0) (0,0,-1) (1,0,0)";
        assert_eq!(code("space: RAS\n", sag).as_deref(), Some("AIR"));
        assert_eq!(
            code("space: left-posterior-superior\n", sag).as_deref(),
            Some("PIL")
        );
        assert_eq!(
            code("space: right-anterior-superior-time\n", sag).as_deref(),
            Some("AIR")
        );
        assert_eq!(code("space: 3D-right-handed\n", sag), None);
        assert_eq!(code("", sag), None);
    }

    #[test]
    fn oriented_files_read_back_oriented() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.nrrd");
        let grid = Grid {
            dims: [2, 3, 4],
            spacing: [0.5, 0.7, 2.0],
            origin: [1.0, 2.0, 3.0],
        };
        for code in [None, Some("LPI"), Some("ASR")] {
            let o = code.map(|c| Orientation::parse(c).unwrap());
            let mut w = create(&p, grid, ScalarType::U8, o).unwrap();
            w.write_slices(&[7; 24]).unwrap();
            w.finish().unwrap();
            let r = open(&p).unwrap();
            assert_eq!(r.info().orientation, o, "{code:?}");
            assert_eq!(r.info().grid, grid, "{code:?}");
        }
    }

    #[test]
    fn gzip_with_byte_skip_and_2d_and_4d() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("g.nrrd");
        let vals: Vec<f32> = (0..12).map(|v| v as f32 * 0.25).collect();
        let mut payload = vec![7u8; 5];
        payload.extend(vals.iter().flat_map(|v| v.to_le_bytes()));
        write(
            &p,
            "NRRD0004\ntype: float\ndimension: 4\nsizes: 1 3 4 1\nspacings: nan 2 3 nan\n\
             endian: little\nencoding: gz\nbyte skip: 5\n\n",
            &gz(&payload),
        );
        let mut r = open(&p).unwrap();
        assert_eq!(r.info().grid.dims, [3, 4, 1]);
        assert_eq!(r.info().grid.spacing, [2.0, 3.0, 1.0]);
        let all = read_all(r.as_mut()).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, f32>(&all), &vals[..]);

        let p2 = dir.path().join("two.nrrd");
        write(
            &p2,
            "NRRD0001\ntype: uchar\ndimension: 2\nsizes: 3 2\nencoding: raw\n\n",
            &[1, 2, 3, 4, 5, 6],
        );
        let mut r = open(&p2).unwrap();
        assert_eq!(r.info().grid.dims, [3, 2, 1]);
        assert_eq!(read_all(r.as_mut()).unwrap(), [1, 2, 3, 4, 5, 6]);

        let p3 = dir.path().join("rgb.nrrd");
        write(
            &p3,
            "NRRD0004\ntype: uchar\ndimension: 4\nsizes: 3 2 2 2\nencoding: raw\n\n",
            &[0; 24],
        );
        let msg = open(&p3).err().unwrap().to_string();
        assert!(
            msg.contains("unsupported") && msg.contains("unu slice"),
            "{msg}"
        );
    }

    #[test]
    fn detached_single_list_and_pattern() {
        let dir = tempfile::tempdir().unwrap();
        let vals: Vec<u16> = (0..18).map(|v| v * 3000).collect();
        let le: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        // Single data file with a text preamble skipped by line skip.
        let mut data = b"junk line one\nline two\n".to_vec();
        data.extend_from_slice(&le);
        std::fs::write(dir.path().join("v.raw"), &data).unwrap();
        let h = dir.path().join("v.nhdr");
        write(
            &h,
            "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 3 2 3\nendian: little\nencoding: raw\n\
             line skip: 2\ndata file: v.raw\n",
            &[],
        );
        let mut r = open(&h).unwrap();
        assert_eq!(
            bytemuck::cast_slice::<u8, u16>(&read_all(r.as_mut()).unwrap()),
            &vals[..]
        );
        // byte skip -1: data at the end.
        write(
            &h,
            "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 3 2 3\nendian: little\nencoding: raw\n\
             byte skip: -1\ndata file: ./v.raw\n",
            &[],
        );
        let mut r = open(&h).unwrap();
        assert_eq!(
            bytemuck::cast_slice::<u8, u16>(&read_all(r.as_mut()).unwrap()),
            &vals[..]
        );
        // One gzip file per slice through a LIST, and raw files through a pattern.
        for z in 0..3 {
            let part = &le[z * 12..(z + 1) * 12];
            std::fs::write(dir.path().join(format!("s{z}.raw.gz")), gz(part)).unwrap();
            std::fs::write(dir.path().join(format!("p{:03}.raw", 2 * z + 1)), part).unwrap();
        }
        write(
            &h,
            "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 3 2 3\nendian: little\nencoding: gzip\n\
             data file: LIST\ns0.raw.gz\ns1.raw.gz\ns2.raw.gz\n",
            &[],
        );
        let mut r = open(&h).unwrap();
        let mut s = vec![0u8; 24];
        r.read_slices(1, &mut s).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, u16>(&s), &vals[6..18]);
        write(
            &h,
            "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 3 2 3\nendian: little\nencoding: raw\n\
             data file: p%03d.raw 1 5 2 2\n",
            &[],
        );
        let mut r = open(&h).unwrap();
        let mut s = vec![0u8; 12];
        r.read_slices(2, &mut s).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, u16>(&s), &vals[12..18]);
        r.read_slices(0, &mut s).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, u16>(&s), &vals[0..6]);
        // A missing piece is named.
        write(
            &h,
            "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 3 2 3\nendian: little\nencoding: raw\n\
             data file: p%03d.raw 1 3 1\n",
            &[],
        );
        let msg = open(&h).err().unwrap().to_string();
        assert!(msg.contains("p002.raw"), "{msg}");
    }

    #[test]
    fn ascii_encoding() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.nrrd");
        write(
            &p,
            "NRRD0004\ntype: double\ndimension: 3\nsizes: 2 1 2\nencoding: ascii\n\n",
            b"0.5 -1\n2 1e2\n",
        );
        let mut r = open(&p).unwrap();
        let all = read_all(r.as_mut()).unwrap();
        assert_eq!(
            bytemuck::cast_slice::<u8, f32>(&all),
            &[0.5, -1.0, 2.0, 100.0]
        );
    }

    #[test]
    fn bad_headers_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("b.nrrd");
        let cases: &[(&str, &[u8], &str)] = &[
            ("PNG\n", b"", "not a NRRD file"),
            ("", b"", "not a NRRD file"),
            ("NRRD0004\ntype: quaternion\n\n", b"", "unknown NRRD type"),
            ("NRRD0004\ntype: block\n\n", b"", "block"),
            (
                "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n",
                b"",
                "endian",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2\nencoding: raw\n\n",
                b"",
                "sizes",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: bz2\n\n",
                b"",
                "bz2",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\n\n",
                b"",
                "encoding",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4294967296 4294967296 4294967296\nencoding: raw\n\n",
                b"",
                "overflows",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n",
                b"1234567",
                "truncated",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n",
                b"",
                "blank line",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\n\n",
                b"notgzip!",
                "nrrd",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 0 2\nencoding: raw\n\n",
                b"",
                "zero",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nspacings: 1 0 1\nencoding: raw\n\n",
                &[0; 8],
                "spacing",
            ),
            (
                "NRRD0004\ntype: uchar\nthis is not a field\n\n",
                b"",
                "neither",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nspace directions: (1,0,0) (0,1,0)\nencoding: raw\n\n",
                &[0; 8],
                "space directions",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nspace directions: (1,0,0 (0,1,0)\nencoding: raw\n\n",
                &[0; 8],
                "not a vector",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: nowhere.raw\n",
                b"",
                "nowhere.raw",
            ),
            (
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 200000\nencoding: gzip\n\n",
                &[0x1f, 0x8b, 8, 0],
                "truncated",
            ),
        ];
        for (header, data, want) in cases {
            write(&p, header, data);
            let result = open(&p).and_then(|mut r| read_all(r.as_mut()).map(|_| ()));
            let msg = result.expect_err(header).to_string();
            assert!(
                msg.to_lowercase().contains(&want.to_lowercase()),
                "header {header:?}: message {msg:?} lacks {want:?}"
            );
            assert!(msg.contains("b.nrrd") || msg.contains("nowhere"), "{msg}");
        }
    }

    #[test]
    fn patterns_format_like_printf() {
        let p = Path::new("h.nhdr");
        assert_eq!(format_pattern("s%03d.raw", 7, p).unwrap(), "s007.raw");
        assert_eq!(format_pattern("s%d.raw", 12, p).unwrap(), "s12.raw");
        assert_eq!(format_pattern("s%3d", -2, p).unwrap(), "s -2");
        assert_eq!(format_pattern("%%s%04i", -2, p).unwrap(), "%s-002");
        assert!(format_pattern("s.raw", 1, p).is_err());
        assert!(format_pattern("%d%d", 1, p).is_err());
        assert!(format_pattern("%s", 1, p).is_err());
    }

    #[test]
    fn writer_header_parses_back() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.nrrd");
        let grid = Grid::new([3, 1, 2])
            .with_spacing([0.1, 2.0, 1e-7])
            .with_origin([-1.5, 0.0, 1e10]);
        let mut w = create(&p, grid, ScalarType::U8, None).unwrap();
        w.write_slices(&[1, 2, 3, 4, 5, 6]).unwrap();
        w.finish().unwrap();
        let h = header_of(&p);
        assert!(h.endian.is_none());
        let r = open(&p).unwrap();
        assert_eq!(r.info().grid, grid);
    }
}
