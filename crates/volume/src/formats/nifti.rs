//! NIfTI-1 reader.
//!
//! Supported subset:
//! - single files `.nii` (memory-mapped at `vox_offset`) and `.nii.gz` (the 348-byte header is
//!   parsed from the decompressed stream, the bytes up to `vox_offset` (extensions) are skipped,
//!   then voxels stream front to back). Gzip is recognised by its magic bytes, whatever the name;
//!   a file named `.gz` must be gzip. Every gzip member's CRC-32 and ISIZE are verified: the read
//!   of the last slice fails if they do not match.
//! - `.hdr`/`.img` pairs (magic `ni1`; the image may be `.img` or `.img.gz`).
//! - either byte order, told apart by `sizeof_hdr` (348 read as little or big endian).
//! - `datatype` 2 (u8), 4 (i16), 8 (i32), 16 (f32), 64 (f64), 256 (i8), 512 (u16), 768 (u32),
//!   1024 (i64), 1280 (u64); binary, complex, RGB(A) and float128 are refused.
//! - `dim[0]` 1–7 where every axis beyond the third has size 1 (so 2D images are one z-slice and
//!   4D files with one volume are read); true time series are refused with a hint.
//! - `pixdim[1..=3]` as spacing (absolute value; zero or non-finite becomes 1 with a warning);
//!   `scl_slope`/`scl_inter` through [`Decoder::with_scale`], which makes the volume f32. The
//!   standard scales when the slope is nonzero, so slope 0 means none; a NaN slope means none too
//!   (as in nibabel and nifti1_io). An infinite slope, a non-finite intercept with a real slope,
//!   or a scaling that takes the source type's range (float data: a voxel) past f32's finite
//!   range is an error.
//! - origin: the translation of the sform (`srow_*[3]`) when `sform_code > 0`, else
//!   `qoffset_x/y/z` when `qform_code > 0`, else zero.
//! - orientation: the sform's matrix when `sform_code > 0`, else the qform's quaternion (with
//!   `qfac` from the sign of `pixdim[0]`) when `qform_code > 0`, reduced to the nearest axis codes
//!   in NIfTI's RAS world ([`Orientation::from_directions`]); neither code set: unknown.
//!
//! Not supported: NIfTI-2 (540-byte header) and Analyze 7.5 (no NIfTI magic), refused with a
//! hint. brickvol grids are axis-aligned: voxel (i, j, k) sits at `origin + (i, j, k) · |pixdim|`, and the
//! qform/sform's rotation and flips are kept only as the orientation's axis codes (which end of each
//! axis is the head, the left, the front), which is what the renderers need to show the patient
//! upright and labelled.

use std::io::Read;
use std::path::Path;

use crate::error::{Result, VolumeError};
use crate::formats::Annotated;
use crate::formats::gzip::GzipReader;
use crate::formats::util::{
    Stream, check_gzip_plausible, is_gzip, named_gz, open_gzip, read_error, skip_bytes,
};
use crate::grid::Grid;
use crate::input::Input;
use crate::orientation::Orientation;
use crate::reader::{MappedReader, StreamReader, VolumeReader};
use crate::scalar::{Decoder, Endian, SourceType, short_num};

/// Size of the NIfTI-1 header.
pub const HEADER_SIZE: usize = 348;

/// What brickvol takes from a NIfTI-1 header.
#[derive(Clone, Debug, PartialEq)]
pub struct NiftiHeader {
    pub endian: Endian,
    pub grid: Grid,
    pub source: SourceType,
    /// Byte offset of the first voxel in the data file.
    pub vox_offset: u64,
    pub slope: f64,
    pub inter: f64,
    /// Magic `ni1`: the voxels are in a separate `.img` file.
    pub pair: bool,
    /// Things the header got wrong that were repaired, reported as warnings.
    pub notes: Vec<String>,
    /// The axis codes of the sform or qform (see the module documentation).
    pub orientation: Option<Orientation>,
}

impl NiftiHeader {
    pub fn decoder(&self) -> Decoder {
        Decoder::new(self.source, self.endian).with_scale(self.slope, self.inter)
    }
}

fn datatype(code: i16, path: &Path) -> Result<SourceType> {
    Ok(match code {
        2 => SourceType::U8,
        4 => SourceType::I16,
        8 => SourceType::I32,
        16 => SourceType::F32,
        64 => SourceType::F64,
        256 => SourceType::I8,
        512 => SourceType::U16,
        768 => SourceType::U32,
        1024 => SourceType::I64,
        1280 => SourceType::U64,
        _ => {
            let what = match code {
                1 => "binary (1 bit)",
                32 => "complex64",
                128 => "RGB24",
                1536 => "float128",
                1792 => "complex128",
                2048 => "complex256",
                2304 => "RGBA32",
                _ => "unknown",
            };
            return Err(VolumeError::Unsupported(format!(
                "{}: NIfTI datatype {code} ({what}) is not a scalar type brickvol reads; convert \
                 to a scalar type (uint8, int16, uint16, float32, ...) first",
                path.display()
            )));
        }
    })
}

/// Parses the 348 header bytes.
pub fn parse_header(h: &[u8; HEADER_SIZE], path: &Path) -> Result<NiftiHeader> {
    let le = i32::from_le_bytes([h[0], h[1], h[2], h[3]]);
    let be = i32::from_be_bytes([h[0], h[1], h[2], h[3]]);
    let endian = if le == 348 {
        Endian::Little
    } else if be == 348 {
        Endian::Big
    } else if le == 540 || be == 540 {
        return Err(VolumeError::Unsupported(format!(
            "{}: this is a NIfTI-2 file (540-byte header); brickvol reads NIfTI-1: convert it, \
             e.g. with nibabel `nib.Nifti1Image(img.dataobj, img.affine).to_filename(...)`",
            path.display()
        )));
    } else {
        return Err(VolumeError::format(
            path,
            format!(
                "not a NIfTI-1 file: sizeof_hdr is {le} (expected 348 in either byte order); \
                 check that the file is NIfTI and not damaged"
            ),
        ));
    };
    let i16_at = |o: usize| {
        let b = [h[o], h[o + 1]];
        match endian {
            Endian::Little => i16::from_le_bytes(b),
            Endian::Big => i16::from_be_bytes(b),
        }
    };
    let f32_at = |o: usize| {
        let b = [h[o], h[o + 1], h[o + 2], h[o + 3]];
        (match endian {
            Endian::Little => f32::from_le_bytes(b),
            Endian::Big => f32::from_be_bytes(b),
        }) as f64
    };

    let magic = &h[344..348];
    let pair = match magic {
        b"n+1\0" => false,
        b"ni1\0" => true,
        _ => {
            let shown: String = magic
                .iter()
                .map(|&b| if b.is_ascii_graphic() { b as char } else { '?' })
                .collect();
            return Err(VolumeError::Unsupported(format!(
                "{}: the header has no NIfTI-1 magic ('n+1' or 'ni1', found '{shown}'): it is an \
                 Analyze 7.5 header or damaged; convert it to NIfTI-1 (e.g. with nibabel or \
                 `fslchfiletype NIFTI_GZ`)",
                path.display()
            )));
        }
    };

    let mut dim = [0i64; 8];
    for (i, d) in dim.iter_mut().enumerate() {
        *d = i16_at(40 + 2 * i) as i64;
    }
    let ndim = dim[0];
    if !(1..=7).contains(&ndim) {
        return Err(VolumeError::format(
            path,
            format!("dim[0] is {ndim}; it must be between 1 and 7: the header is corrupt"),
        ));
    }
    let ndim = ndim as usize;
    for (i, &d) in dim.iter().enumerate().take(ndim + 1).skip(1) {
        if d < 1 {
            return Err(VolumeError::format(
                path,
                format!("dim[{i}] is {d}; every used axis needs at least one voxel"),
            ));
        }
    }
    let extra: Vec<i64> = (4..=ndim).map(|i| dim[i]).collect();
    if extra.iter().any(|&d| d != 1) {
        let volumes: i64 = extra.iter().product();
        return Err(VolumeError::Unsupported(format!(
            "{}: {ndim}D NIfTI with dim[4..] = {extra:?} ({volumes} volumes); brickvol reads one \
             3D scalar volume: extract one, e.g. `fslroi IN OUT 0 1` or nibabel's `img.slicer[..., 0]`",
            path.display()
        )));
    }
    let mut dims = [1usize; 3];
    for (a, d) in dims.iter_mut().enumerate().take(ndim.min(3)) {
        *d = dim[a + 1] as usize;
    }

    let source = datatype(i16_at(70), path)?;

    let mut notes = Vec::new();
    let mut spacing = [1.0f64; 3];
    for (a, s) in spacing.iter_mut().enumerate() {
        let p = f32_at(80 + 4 * a);
        if p.is_finite() && p != 0.0 {
            *s = p.abs();
        } else if a < ndim {
            notes.push(format!(
                "{}: pixdim[{}] is {p}; using spacing 1 along {}",
                path.display(),
                a + 1,
                crate::grid::AXES[a]
            ));
        }
    }

    let raw_offset = f32_at(108);
    if !(0.0..=1e18).contains(&raw_offset) {
        return Err(VolumeError::format(
            path,
            format!("vox_offset is {raw_offset}; it must be a byte offset: the header is corrupt"),
        ));
    }
    let mut vox_offset = raw_offset as u64;
    if !pair && vox_offset < 352 {
        // As nibabel does: a single-file NIfTI's voxels cannot start inside its header.
        notes.push(format!(
            "{}: vox_offset {raw_offset} lies inside the header; reading voxels from byte 352",
            path.display()
        ));
        vox_offset = 352;
    }

    let (slope, inter) = scaling(f32_at(112), f32_at(116), source, path)?;

    let qform_code = i16_at(252);
    let sform_code = i16_at(254);
    // Rotation and flips are dropped (see the module header): only the translation is kept.
    let origin = if sform_code > 0 {
        [f32_at(280 + 12), f32_at(296 + 12), f32_at(312 + 12)]
    } else if qform_code > 0 {
        [f32_at(268), f32_at(272), f32_at(276)]
    } else {
        [0.0; 3]
    };
    let orientation = if sform_code > 0 {
        let row = |o: usize| [f32_at(o), f32_at(o + 4), f32_at(o + 8)];
        let (x, y, z) = (row(280), row(296), row(312));
        Orientation::from_directions(
            std::array::from_fn(|a| [x[a], y[a], z[a]]),
            Orientation::RAS,
        )
    } else if qform_code > 0 {
        let qfac = if f32_at(76) < 0.0 { -1.0 } else { 1.0 };
        qform_orientation([f32_at(256), f32_at(260), f32_at(264)], qfac)
    } else {
        None
    };
    let grid = Grid {
        dims,
        spacing,
        origin,
    };
    grid.validate(&path.display().to_string())?;
    Ok(NiftiHeader {
        orientation,
        endian,
        grid,
        source,
        vox_offset,
        slope,
        inter,
        pair,
        notes,
    })
}

/// The orientation of a qform's quaternion `(b, c, d)` (`a = √(1 − b² − c² − d²)`) and `qfac`
/// (−1 flips the third axis): the rotation matrix of `nifti1.h`, whose columns are the voxel axes
/// in RAS.
fn qform_orientation([b, c, d]: [f64; 3], qfac: f64) -> Option<Orientation> {
    let a = (1.0 - (b * b + c * c + d * d)).max(0.0).sqrt();
    let r = [
        [
            a * a + b * b - c * c - d * d,
            2.0 * (b * c - a * d),
            2.0 * (b * d + a * c),
        ],
        [
            2.0 * (b * c + a * d),
            a * a + c * c - b * b - d * d,
            2.0 * (c * d - a * b),
        ],
        [
            2.0 * (b * d - a * c),
            2.0 * (c * d + a * b),
            a * a + d * d - c * c - b * b,
        ],
    ];
    let column = |j: usize| {
        let s = if j == 2 { qfac } else { 1.0 };
        [r[0][j] * s, r[1][j] * s, r[2][j] * s]
    };
    Orientation::from_directions([column(0), column(1), column(2)], Orientation::RAS)
}

/// The scaling of the voxels: `(scl_slope, scl_inter)`, or `(0, 0)` for none.
///
/// NIfTI-1 (`nifti1.h`, "DATA SCALING"): "If the scl_slope field is nonzero, then each voxel value
/// in the dataset should be scaled as y = scl_slope * x + scl_inter". So slope 0 means no scaling
/// and the intercept is then unused. A NaN slope is read as no scaling too, as nibabel and
/// nifti1_io do (nibabel writes NaN into both fields of unscaled images). An infinite slope, or a
/// non-finite intercept with a real slope, would turn every voxel into ±inf or NaN, and a scaling
/// that takes the source type's range beyond f32 (scaled voxels are stored as f32) would turn
/// large voxels into infinities: all three are refused here, instead of storing garbage. Float
/// sources have no fixed range; their voxels are checked as they are decoded.
fn scaling(slope: f64, inter: f64, source: SourceType, path: &Path) -> Result<(f64, f64)> {
    if slope == 0.0 || slope.is_nan() {
        return Ok((0.0, 0.0));
    }
    let fix = "fix the header's scl_slope/scl_inter (e.g. with nibabel: \
               `img.header.set_slope_inter(slope, inter)`, or `(None, None)` for unscaled data)";
    if slope.is_infinite() {
        return Err(VolumeError::format(
            path,
            format!(
                "scl_slope is {slope}: the NIfTI-1 standard scales every voxel by a nonzero \
                 scl_slope (0 means unscaled), and an infinite one makes every voxel infinite or \
                 NaN; {fix}"
            ),
        ));
    }
    if !inter.is_finite() {
        return Err(VolumeError::format(
            path,
            format!(
                "scl_inter is {inter} while scl_slope is {}: every scaled voxel \
                 (scl_slope * x + scl_inter) would be {inter}; {fix}",
                short_num(slope)
            ),
        ));
    }
    if let Some((lo, hi)) = source.integer_range() {
        let (a, b) = (lo * slope + inter, hi * slope + inter);
        let (min, max) = (a.min(b), a.max(b));
        if min < -(f32::MAX as f64) || max > f32::MAX as f64 {
            return Err(VolumeError::format(
                path,
                format!(
                    "scl_slope {} and scl_inter {} scale the {} range [{lo}, {hi}] to [{}, {}], \
                     beyond f32's finite range (±{:e}) in which scaled voxels are stored; {fix}",
                    short_num(slope),
                    short_num(inter),
                    source.name(),
                    short_num(min),
                    short_num(max),
                    f32::MAX
                ),
            ));
        }
    }
    Ok((slope, inter))
}

fn read_exact_or(stream: &mut dyn Read, buf: &mut [u8], path: &Path) -> Result<()> {
    let mut got = 0;
    while got < buf.len() {
        match stream.read(&mut buf[got..]) {
            Ok(0) => {
                return Err(VolumeError::format(
                    path,
                    format!(
                        "the file ends after {got} bytes, inside the {HEADER_SIZE}-byte NIfTI-1 \
                         header; it is truncated or not NIfTI"
                    ),
                ));
            }
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(read_error(path, e)),
        }
    }
    Ok(())
}

type GzStream = GzipReader<Stream>;

/// Whether `input` is read through gzip: its bytes start with the gzip magic, or its name ends
/// in `.gz` (then bytes that are not gzip are an error, not a misread).
fn gzipped(input: &Input) -> Result<bool> {
    Ok(named_gz(input.path()) || is_gzip(input)?)
}

/// Reads the header of `input` (gzip or not). With gzip, also returns the stream positioned
/// just after the header.
fn read_header(input: &Input) -> Result<(NiftiHeader, Option<GzStream>)> {
    let path = input.path();
    let mut buf = [0u8; HEADER_SIZE];
    if gzipped(input)? {
        let mut gz = open_gzip(input, 0)?;
        read_exact_or(&mut gz, &mut buf, path)?;
        Ok((parse_header(&buf, path)?, Some(gz)))
    } else {
        let mut file = input.open_at(0)?;
        read_exact_or(&mut file, &mut buf, path)?;
        Ok((parse_header(&buf, path)?, None))
    }
}

/// The `.img` (or `.img.gz`) beside a `.hdr`.
fn image_file(header: &Input) -> Result<Input> {
    let path = header.path();
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let lower = name.to_ascii_lowercase();
    let mut stem_len = name.len();
    for ext in [".gz", ".hdr", ".nii"] {
        if lower[..stem_len].ends_with(ext) {
            stem_len -= ext.len();
        }
    }
    let stem = &name[..stem_len];
    let candidates = [".img", ".img.gz", ".IMG", ".IMG.GZ"];
    for ext in candidates {
        let p = header.sibling(path.with_file_name(format!("{stem}{ext}")))?;
        if p.exists() {
            return Ok(p);
        }
    }
    Err(VolumeError::format(
        path,
        format!(
            "the header's magic 'ni1' says the voxels are in a separate image file, but neither \
             {stem}.img nor {stem}.img.gz exists beside it"
        ),
    ))
}

/// Opens a NIfTI-1 volume.
pub fn open(path: &Path) -> Result<Box<dyn VolumeReader>> {
    open_input(&Input::File(path.into()))
}

pub(crate) fn open_input(input: &Input) -> Result<Box<dyn VolumeReader>> {
    let path = input.path();
    let (header, gz) = read_header(input)?;
    let decoder = header.decoder();
    let grid = header.grid;
    let data_bytes = grid
        .checked_voxels(&path.display().to_string())?
        .checked_mul(header.source.size() as u64)
        .ok_or_else(|| VolumeError::Size {
            context: path.display().to_string(),
            message: format!("{:?} voxels overflow 64 bits of bytes", grid.dims),
        })?;
    let notes = header.notes.clone();
    let reader: Box<dyn VolumeReader> = if header.pair {
        let img = image_file(input)?;
        let img_path = img.path();
        if gzipped(&img)? {
            check_gzip_plausible(
                img_path,
                img.len()?,
                data_bytes.saturating_add(header.vox_offset),
            )?;
            let mut stream = open_gzip(&img, 0)?;
            skip_bytes(&mut stream, header.vox_offset, img_path, "vox_offset")?;
            Box::new(StreamReader::new(
                img_path,
                grid,
                Box::new(stream),
                decoder,
                "nifti",
            )?)
        } else {
            Box::new(MappedReader::from_input(
                &img,
                grid,
                header.vox_offset,
                decoder,
                "nifti",
            )?)
        }
    } else if let Some(mut stream) = gz {
        check_gzip_plausible(
            path,
            input.len()?,
            data_bytes.saturating_add(header.vox_offset),
        )?;
        let extensions = header.vox_offset - HEADER_SIZE as u64;
        skip_bytes(&mut stream, extensions, path, "header extensions")?;
        Box::new(StreamReader::new(
            path,
            grid,
            Box::new(stream),
            decoder,
            "nifti",
        )?)
    } else {
        Box::new(MappedReader::from_input(
            input,
            grid,
            header.vox_offset,
            decoder,
            "nifti",
        )?)
    };
    Ok(Annotated::oriented(reader, notes, header.orientation))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::reader::read_all;
    use crate::scalar::ScalarType;
    use std::io::Write;

    /// A NIfTI-1 header with the fields brickvol reads.
    pub(crate) struct Fixture {
        pub big: bool,
        pub dim: [i16; 8],
        pub datatype: i16,
        pub pixdim: [f32; 8],
        pub vox_offset: f32,
        pub slope: f32,
        pub inter: f32,
        pub qform: i16,
        pub sform: i16,
        pub qoffset: [f32; 3],
        pub srow_t: [f32; 3],
        /// The sform's 3×3 matrix, row by row.
        pub srow_m: [[f32; 3]; 3],
        /// The qform's quaternion `(b, c, d)`.
        pub quatern: [f32; 3],
        pub magic: [u8; 4],
    }

    impl Default for Fixture {
        fn default() -> Self {
            Fixture {
                big: false,
                dim: [3, 2, 3, 4, 1, 1, 1, 1],
                datatype: 4,
                pixdim: [1.0, 0.5, 0.75, 2.0, 1.0, 0.0, 0.0, 0.0],
                vox_offset: 352.0,
                slope: 0.0,
                inter: 0.0,
                qform: 0,
                sform: 0,
                qoffset: [0.0; 3],
                srow_t: [0.0; 3],
                srow_m: [[0.0; 3]; 3],
                quatern: [0.0; 3],
                magic: *b"n+1\0",
            }
        }
    }

    impl Fixture {
        pub fn bytes(&self) -> Vec<u8> {
            let mut h = vec![0u8; 352];
            let big = self.big;
            let i32b = |v: i32| {
                if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            };
            let i16b = |v: i16| {
                if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            };
            let f32b = |v: f32| {
                if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            };
            h[0..4].copy_from_slice(&i32b(348));
            for (i, d) in self.dim.iter().enumerate() {
                h[40 + 2 * i..42 + 2 * i].copy_from_slice(&i16b(*d));
            }
            h[70..72].copy_from_slice(&i16b(self.datatype));
            for (i, p) in self.pixdim.iter().enumerate() {
                h[76 + 4 * i..80 + 4 * i].copy_from_slice(&f32b(*p));
            }
            h[108..112].copy_from_slice(&f32b(self.vox_offset));
            h[112..116].copy_from_slice(&f32b(self.slope));
            h[116..120].copy_from_slice(&f32b(self.inter));
            h[252..254].copy_from_slice(&i16b(self.qform));
            h[254..256].copy_from_slice(&i16b(self.sform));
            for i in 0..3 {
                h[268 + 4 * i..272 + 4 * i].copy_from_slice(&f32b(self.qoffset[i]));
                let o = 280 + 16 * i + 12;
                h[o..o + 4].copy_from_slice(&f32b(self.srow_t[i]));
                h[256 + 4 * i..260 + 4 * i].copy_from_slice(&f32b(self.quatern[i]));
                for j in 0..3 {
                    let o = 280 + 16 * i + 4 * j;
                    h[o..o + 4].copy_from_slice(&f32b(self.srow_m[i][j]));
                }
            }
            h[344..348].copy_from_slice(&self.magic);
            h
        }
    }

    fn gz(data: &[u8]) -> Vec<u8> {
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        e.write_all(data).unwrap();
        e.finish().unwrap()
    }

    fn i16_data(big: bool) -> (Vec<i16>, Vec<u8>) {
        let vals: Vec<i16> = (0..24).map(|v| v * 111 - 1000).collect();
        let bytes = vals
            .iter()
            .flat_map(|v| {
                if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            })
            .collect();
        (vals, bytes)
    }

    #[test]
    fn little_and_big_endian_nii_and_gz() {
        let dir = tempfile::tempdir().unwrap();
        for big in [false, true] {
            for gzip in [false, true] {
                let fx = Fixture {
                    big,
                    qform: 1,
                    qoffset: [-10.0, 20.0, 30.5],
                    ..Fixture::default()
                };
                let (vals, data) = i16_data(big);
                let mut file = fx.bytes();
                file.extend_from_slice(&data);
                let name = if gzip { "v.nii.gz" } else { "v.nii" };
                let p = dir.path().join(name);
                std::fs::write(&p, if gzip { gz(&file) } else { file }).unwrap();
                let mut r = open(&p).unwrap();
                let info = r.info().clone();
                assert_eq!(info.format, "nifti");
                assert_eq!(info.scalar, ScalarType::I16);
                assert_eq!(info.grid.dims, [2, 3, 4]);
                assert_eq!(info.grid.spacing, [0.5, 0.75, 2.0]);
                assert_eq!(info.grid.origin, [-10.0, 20.0, 30.5]);
                let all = read_all(r.as_mut()).unwrap();
                assert_eq!(
                    bytemuck::cast_slice::<u8, i16>(&all),
                    &vals[..],
                    "{big} {gzip}"
                );
                assert!(r.warnings().is_empty());
            }
        }
    }

    #[test]
    fn scaling_sform_extensions_and_2d() {
        let dir = tempfile::tempdir().unwrap();
        let fx = Fixture {
            dim: [2, 3, 2, 0, 0, 0, 0, 0],
            datatype: 2,
            pixdim: [1.0, -2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            vox_offset: 368.0,
            slope: 0.5,
            inter: -1.0,
            qform: 1,
            sform: 2,
            qoffset: [9.0, 9.0, 9.0],
            srow_t: [1.0, 2.0, 3.0],
            ..Fixture::default()
        };
        let mut file = fx.bytes();
        file.extend_from_slice(&[0xee; 16]); // an extension block
        file.extend_from_slice(&[0, 2, 4, 6, 8, 10]);
        for gzip in [false, true] {
            let p = dir.path().join(if gzip { "s.nii.gz" } else { "s.nii" });
            std::fs::write(&p, if gzip { gz(&file) } else { file.clone() }).unwrap();
            let mut r = open(&p).unwrap();
            let info = r.info().clone();
            assert_eq!(info.scalar, ScalarType::F32);
            assert_eq!(info.source_type, SourceType::U8);
            assert_eq!(info.grid.dims, [3, 2, 1]);
            assert_eq!(info.grid.spacing, [2.0, 3.0, 1.0]);
            assert_eq!(info.grid.origin, [1.0, 2.0, 3.0]);
            let all = read_all(r.as_mut()).unwrap();
            assert_eq!(
                bytemuck::cast_slice::<u8, f32>(&all),
                &[-1.0, 0.0, 1.0, 2.0, 3.0, 4.0]
            );
        }
    }

    #[test]
    fn orientation_from_the_sform_else_the_qform() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("o.nii");
        let orientation = |fx: &Fixture| {
            let mut file = fx.bytes();
            file.extend_from_slice(&i16_data(false).1);
            std::fs::write(&p, file).unwrap();
            open(&p).unwrap().info().orientation.map(|o| o.code())
        };
        let unknown = Fixture::default();
        assert_eq!(orientation(&unknown), None);
        // Identity quaternion: RAS; qfac −1 (pixdim[0] < 0) flips z: RAI.
        let mut fx = Fixture {
            qform: 1,
            ..Fixture::default()
        };
        assert_eq!(orientation(&fx).as_deref(), Some("RAS"));
        fx.pixdim[0] = -1.0;
        assert_eq!(orientation(&fx).as_deref(), Some("RAI"));
        // 180° about z (d = 1): x and y reversed, DICOM's LPS.
        fx.pixdim[0] = 1.0;
        fx.quatern = [0.0, 0.0, 1.0];
        assert_eq!(orientation(&fx).as_deref(), Some("LPS"));
        // The sform wins over the qform: x anterior, y left (spacing 0.5), z inferior, tilted.
        fx.sform = 1;
        fx.srow_m = [[0.05, -0.5, 0.0], [0.5, 0.0, 0.1], [0.0, 0.02, -2.0]];
        assert_eq!(orientation(&fx).as_deref(), Some("ALI"));
    }

    #[test]
    fn hdr_img_pair_and_4d_with_one_volume() {
        let dir = tempfile::tempdir().unwrap();
        let fx = Fixture {
            dim: [4, 2, 3, 4, 1, 1, 1, 1],
            datatype: 512,
            vox_offset: 0.0,
            magic: *b"ni1\0",
            ..Fixture::default()
        };
        let vals: Vec<u16> = (0..24).map(|v| v * 2000).collect();
        std::fs::write(dir.path().join("pair.hdr"), &fx.bytes()[..348]).unwrap();
        let data: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(dir.path().join("pair.img.gz"), gz(&data)).unwrap();
        let mut r = open(&dir.path().join("pair.hdr")).unwrap();
        assert_eq!(r.info().scalar, ScalarType::U16);
        let all = read_all(r.as_mut()).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, u16>(&all), &vals[..]);
    }

    #[test]
    fn every_datatype_reads() {
        let dir = tempfile::tempdir().unwrap();
        let cases: [(i16, SourceType); 10] = [
            (2, SourceType::U8),
            (4, SourceType::I16),
            (8, SourceType::I32),
            (16, SourceType::F32),
            (64, SourceType::F64),
            (256, SourceType::I8),
            (512, SourceType::U16),
            (768, SourceType::U32),
            (1024, SourceType::I64),
            (1280, SourceType::U64),
        ];
        for (code, st) in cases {
            let fx = Fixture {
                dim: [3, 2, 1, 1, 1, 1, 1, 1],
                datatype: code,
                big: true,
                ..Fixture::default()
            };
            let mut file = fx.bytes();
            // Values 1 and 2 in big-endian of the type.
            for v in [1u8, 2] {
                let mut b = vec![0u8; st.size()];
                match st {
                    SourceType::F32 => b.copy_from_slice(&(v as f32).to_be_bytes()),
                    SourceType::F64 => b.copy_from_slice(&(v as f64).to_be_bytes()),
                    _ => *b.last_mut().unwrap() = v,
                }
                file.extend_from_slice(&b);
            }
            let p = dir.path().join(format!("t{code}.nii"));
            std::fs::write(&p, &file).unwrap();
            let mut r = open(&p).unwrap();
            assert_eq!(r.info().source_type, st);
            let all = read_all(r.as_mut()).unwrap();
            let vals: Vec<f64> = crate::with_scalar!(r.info().scalar, T => {
                bytemuck::cast_slice::<u8, T>(&all).iter().map(|v| crate::Scalar::to_f64(*v)).collect()
            });
            assert_eq!(vals, [1.0, 2.0], "datatype {code}");
        }
    }

    #[test]
    fn bad_headers_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.nii");
        let (_, data) = i16_data(false);
        let with = |fx: Fixture| {
            let mut f = fx.bytes();
            f.extend_from_slice(&data);
            f
        };
        let mut nifti2 = vec![0u8; 600];
        nifti2[0..4].copy_from_slice(&540i32.to_le_bytes());
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (vec![], "ends after 0 bytes"),
            (vec![1, 2, 3], "ends after 3 bytes"),
            (vec![0u8; 400], "not a NIfTI-1"),
            (nifti2, "NIfTI-2"),
            (
                with(Fixture {
                    magic: *b"abcd",
                    ..Fixture::default()
                }),
                "Analyze",
            ),
            (
                with(Fixture {
                    datatype: 128,
                    ..Fixture::default()
                }),
                "RGB24",
            ),
            (
                with(Fixture {
                    datatype: 32,
                    ..Fixture::default()
                }),
                "complex",
            ),
            (
                with(Fixture {
                    datatype: 99,
                    ..Fixture::default()
                }),
                "datatype 99",
            ),
            (
                with(Fixture {
                    dim: [9, 1, 1, 1, 1, 1, 1, 1],
                    ..Fixture::default()
                }),
                "dim[0]",
            ),
            (
                with(Fixture {
                    dim: [3, 2, -3, 4, 1, 1, 1, 1],
                    ..Fixture::default()
                }),
                "dim[2]",
            ),
            (
                with(Fixture {
                    dim: [4, 2, 3, 4, 5, 1, 1, 1],
                    ..Fixture::default()
                }),
                "fslroi",
            ),
            (
                with(Fixture {
                    dim: [3, 32767, 32767, 32767, 1, 1, 1, 1],
                    ..Fixture::default()
                }),
                "truncated",
            ),
            (
                with(Fixture {
                    dim: [3, 2, 3, 5, 1, 1, 1, 1],
                    ..Fixture::default()
                }),
                "truncated",
            ),
            (
                with(Fixture {
                    vox_offset: f32::NAN,
                    ..Fixture::default()
                }),
                "vox_offset",
            ),
            (
                with(Fixture {
                    vox_offset: -4.0,
                    ..Fixture::default()
                }),
                "vox_offset",
            ),
            (
                with(Fixture {
                    magic: *b"ni1\0",
                    ..Fixture::default()
                }),
                "bad.img",
            ),
        ];
        for (bytes, want) in cases {
            std::fs::write(&p, &bytes).unwrap();
            let msg = open(&p).err().expect(want).to_string();
            assert!(msg.contains(want), "{msg:?} lacks {want:?}");
            assert!(msg.contains("bad."), "{msg}");
        }
        // The same through gzip: truncation is found while streaming.
        let pg = dir.path().join("bad.nii.gz");
        let mut short = with(Fixture::default());
        short.truncate(352 + 20);
        std::fs::write(&pg, gz(&short)).unwrap();
        let mut r = open(&pg).unwrap();
        let msg = read_all(r.as_mut()).unwrap_err().to_string();
        assert!(msg.contains("truncated"), "{msg}");
        let whole = gz(&with(Fixture::default()));
        for cut in [0, 5, 30, whole.len() / 2] {
            std::fs::write(&pg, &whole[..cut]).unwrap();
            let r = open(&pg).and_then(|mut r| read_all(r.as_mut()));
            let msg = r.unwrap_err().to_string();
            assert!(msg.contains("bad.nii.gz"), "{msg}");
        }
    }

    /// scl_slope/scl_inter as the NIfTI-1 standard defines them ("if scl_slope is nonzero, y =
    /// scl_slope * x + scl_inter"): slope 0 is no scaling, so is NaN (what nibabel and nifti1_io
    /// do, and what nibabel writes for unscaled images); an infinite slope, a non-finite
    /// intercept with a real slope, or a scaling that takes the source type past f32's finite
    /// range is refused instead of producing infinities.
    #[test]
    fn scale_factors_that_break_f32_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("scl.nii");
        let (vals, data) = i16_data(false);
        let write = |fx: Fixture, data: &[u8]| {
            let mut f = fx.bytes();
            f.extend_from_slice(data);
            std::fs::write(&p, &f).unwrap();
        };
        let scaled = |slope: f32, inter: f32| Fixture {
            slope,
            inter,
            ..Fixture::default()
        };
        // No scaling: slope 0 (whatever the intercept) or NaN; i16 stays i16.
        for (slope, inter) in [
            (0.0, 0.0),
            (0.0, 5.0),
            (0.0, f32::NAN),
            (0.0, f32::INFINITY),
            (f32::NAN, f32::NAN),
            (f32::NAN, 3.0),
        ] {
            write(scaled(slope, inter), &data);
            let mut r = open(&p).unwrap_or_else(|e| panic!("{slope} {inter}: {e}"));
            assert_eq!(r.info().scalar, ScalarType::I16, "{slope} {inter}");
            let all = read_all(r.as_mut()).unwrap();
            assert_eq!(bytemuck::cast_slice::<u8, i16>(&all), &vals[..]);
        }
        // Refused at open, naming the field.
        for (slope, inter, want) in [
            (f32::INFINITY, 0.0, "scl_slope is inf"),
            (f32::NEG_INFINITY, 0.0, "scl_slope is -inf"),
            (2.0, f32::NAN, "scl_inter is NaN"),
            (2.0, f32::INFINITY, "scl_inter is inf"),
            (1e38, 0.0, "beyond f32"),
            (-1e38, 0.0, "beyond f32"),
            (1e34, 3.0e38, "beyond f32"),
        ] {
            write(scaled(slope, inter), &data);
            let msg = open(&p).err().expect(want).to_string();
            assert!(
                msg.contains(want) && msg.contains("scl.nii"),
                "{msg:?} lacks {want:?}"
            );
        }
        // Large but representable: u8 × 1e36 reaches 2.55e38 < f32::MAX.
        let fx = Fixture {
            datatype: 2,
            slope: 1e36,
            ..Fixture::default()
        };
        write(fx, &[255u8; 24]);
        let mut r = open(&p).unwrap();
        let all = read_all(r.as_mut()).unwrap();
        assert!(
            bytemuck::cast_slice::<u8, f32>(&all)
                .iter()
                .all(|v| v.is_finite())
        );
        // Float data: the range depends on the values, so the voxel that overflows is an error
        // when it is read; the rest of the file reads.
        let floats = |v: [f32; 24]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        let mut v = [0.5f32; 24];
        let fx = || Fixture {
            datatype: 16,
            slope: 1e30,
            ..Fixture::default()
        };
        write(fx(), &floats(v));
        let mut r = open(&p).unwrap();
        read_all(r.as_mut()).unwrap();
        v[17] = 1e10;
        write(fx(), &floats(v));
        let mut r = open(&p).unwrap();
        let msg = read_all(r.as_mut()).unwrap_err().to_string();
        assert!(
            msg.contains("scl.nii") && msg.contains("voxel 17") && msg.contains("beyond f32"),
            "{msg}"
        );
        // NaN and infinite voxels of float data stay what they are.
        v[17] = f32::INFINITY;
        v[3] = f32::NAN;
        write(fx(), &floats(v));
        let mut r = open(&p).unwrap();
        let all = read_all(r.as_mut()).unwrap();
        let got = bytemuck::cast_slice::<u8, f32>(&all);
        assert!(got[3].is_nan() && got[17] == f32::INFINITY);
    }

    #[test]
    fn zero_pixdim_and_low_offset_are_repaired_with_warnings() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.nii");
        let fx = Fixture {
            pixdim: [1.0, 0.0, f32::NAN, 2.0, 0.0, 0.0, 0.0, 0.0],
            vox_offset: 0.0,
            ..Fixture::default()
        };
        let (vals, data) = i16_data(false);
        let mut f = fx.bytes();
        f.extend_from_slice(&data);
        std::fs::write(&p, &f).unwrap();
        let mut r = open(&p).unwrap();
        assert_eq!(r.info().grid.spacing, [1.0, 1.0, 2.0]);
        assert_eq!(r.warnings().len(), 3, "{:?}", r.warnings());
        let all = read_all(r.as_mut()).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, i16>(&all), &vals[..]);
    }
}
