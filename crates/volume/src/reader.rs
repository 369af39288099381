//! Streaming volume readers: one trait, two data paths (memory-mapped and sequential streams), and
//! the dispatch from a path to the right format.

use std::io::Read;
use std::path::{Path, PathBuf};

use crate::error::{Result, VolumeError};
use crate::grid::Grid;
use crate::input::{Bytes, Input};
use crate::orientation::Orientation;
use crate::scalar::{Decoder, Endian, Lost, ScalarType, SourceType};

/// What a reader knows about its volume before reading any voxel.
#[derive(Clone, Debug, PartialEq)]
pub struct VolumeInfo {
    pub grid: Grid,
    /// The type voxels are delivered in.
    pub scalar: ScalarType,
    /// The type the file holds (may differ from `scalar`, see [`SourceType::stored`]).
    pub source_type: SourceType,
    /// Short format name: "raw", "nrrd", "nifti", "vtk", "slices", "synthetic".
    pub format: &'static str,
    pub path: PathBuf,
    /// Where the voxel axes point in the patient, when the file says (NIfTI qform/sform, NRRD
    /// `space` and `space directions`); `None` when it does not.
    pub orientation: Option<Orientation>,
}

impl VolumeInfo {
    pub fn slice_bytes(&self) -> usize {
        self.grid.slice_voxels() * self.scalar.size()
    }
}

/// A volume delivered z-slice by z-slice, so no reader ever holds a whole volume.
///
/// Slices are delivered in the stored type ([`VolumeInfo::scalar`]), native byte order, x fastest.
pub trait VolumeReader: Send {
    fn info(&self) -> &VolumeInfo;

    /// Fills `dst` with the consecutive slices `z0 .. z0 + dst.len() / slice_bytes`.
    ///
    /// `dst.len()` must be a whole number of slices. Streaming readers (compressed or text files)
    /// accept only `z0` at or after the end of the previous read and return an error otherwise;
    /// memory-mapped readers accept any `z0`.
    fn read_slices(&mut self, z0: usize, dst: &mut [u8]) -> Result<()>;

    /// Warnings gathered so far, such as values that changed converting u32 to f32.
    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }
}

/// Checks a slice request against the volume; returns the number of slices.
pub(crate) fn check_request(info: &VolumeInfo, z0: usize, dst: &[u8]) -> Result<usize> {
    let sb = info.slice_bytes();
    if sb == 0 || !dst.len().is_multiple_of(sb) {
        return Err(VolumeError::Invalid(format!(
            "{}: read of {} bytes is not a whole number of {sb}-byte slices",
            info.path.display(),
            dst.len()
        )));
    }
    let n = dst.len() / sb;
    if z0.checked_add(n).is_none_or(|end| end > info.grid.dims[2]) {
        return Err(VolumeError::Invalid(format!(
            "{}: slices {z0}..{} requested but the volume has {}",
            info.path.display(),
            z0.saturating_add(n),
            info.grid.dims[2]
        )));
    }
    Ok(n)
}

fn lost_warning(info: &VolumeInfo, lost: &Lost) -> Vec<String> {
    lost.warnings(&info.path, info.source_type.name(), info.scalar.name())
}

/// Uncompressed voxels at a byte offset of a file, read through a read-only memory map.
///
/// Used for raw files and the raw encodings of NRRD, NIfTI and VTK. Pages are released from the
/// resident set as slices are consumed, so a file far larger than memory streams in bounded memory.
/// Bytes of a mapped input asked for ahead of the slices being read.
const READ_AHEAD: usize = 64 << 20;

pub struct MappedReader {
    info: VolumeInfo,
    map: Bytes,
    offset: usize,
    decoder: Decoder,
    lost: Lost,
    /// Bytes of the map up to which read-ahead has been asked for.
    ahead: usize,
}

impl MappedReader {
    /// Maps `path` and checks that `offset + dims · source size` bytes are there.
    pub fn open(
        path: &Path,
        grid: Grid,
        offset: u64,
        decoder: Decoder,
        format: &'static str,
    ) -> Result<MappedReader> {
        MappedReader::from_input(&Input::File(path.into()), grid, offset, decoder, format)
    }

    /// [`MappedReader::open`] for any input (a file is mapped, a memory input used as it is).
    pub(crate) fn from_input(
        input: &Input,
        grid: Grid,
        offset: u64,
        decoder: Decoder,
        format: &'static str,
    ) -> Result<MappedReader> {
        let path = input.path();
        let ctx = path.display().to_string();
        grid.validate(&ctx)?;
        let len = input.len()?;
        let need = grid
            .checked_voxels(&ctx)?
            .checked_mul(decoder.source.size() as u64)
            .and_then(|b| b.checked_add(offset))
            .ok_or_else(|| VolumeError::Size {
                context: ctx.clone(),
                message: format!("{:?} voxels at offset {offset} overflow 64 bits", grid.dims),
            })?;
        if len < need {
            return Err(VolumeError::Truncated {
                path: path.into(),
                expected: need.saturating_sub(offset),
                actual: len.saturating_sub(offset),
            });
        }
        if need > usize::MAX as u64 {
            return Err(VolumeError::Unsupported(format!(
                "{ctx}: {need} bytes cannot be mapped on this platform"
            )));
        }
        let map = input.bytes()?;
        if (map.len() as u64) < need {
            // The file shrank between its length and its map.
            return Err(VolumeError::Truncated {
                path: path.into(),
                expected: need.saturating_sub(offset),
                actual: (map.len() as u64).saturating_sub(offset),
            });
        }
        Ok(MappedReader {
            info: VolumeInfo {
                grid,
                scalar: decoder.stored(),
                source_type: decoder.source,
                format,
                path: path.into(),
                orientation: None,
            },
            map,
            offset: offset as usize,
            decoder,
            lost: Lost::default(),
            ahead: 0,
        })
    }
}

impl VolumeReader for MappedReader {
    fn info(&self) -> &VolumeInfo {
        &self.info
    }

    fn read_slices(&mut self, z0: usize, dst: &mut [u8]) -> Result<()> {
        let n = check_request(&self.info, z0, dst)?;
        // Sizes were checked at open, so these products fit.
        let src_slice = self.info.grid.slice_voxels() * self.decoder.source.size();
        let start = self.offset + z0 * src_slice;
        let len = n * src_slice;
        // Keep the kernel reading a window ahead of the slices, so a cold file streams at the
        // device's speed instead of one fault's read-ahead at a time.
        let end = start + len;
        if let Bytes::Map(map) = &self.map
            && end + READ_AHEAD / 2 > self.ahead
        {
            let from = self.ahead.max(end);
            crate::mmap::will_need(map, from, READ_AHEAD);
            self.ahead = from + READ_AHEAD;
        }
        let first = (z0 * self.info.grid.slice_voxels()) as u64;
        let lost = self
            .decoder
            .decode_at(&self.map[start..end], dst, &self.info.path, first)?;
        self.lost.add(&lost);
        if let Bytes::Map(map) = &self.map {
            crate::mmap::release(map, start, len);
        }
        Ok(())
    }

    fn warnings(&self) -> Vec<String> {
        lost_warning(&self.info, &self.lost)
    }
}

/// Voxels read front to back from a byte stream (gzip-compressed NRRD and NIfTI). Holds one read's
/// worth of source bytes at a time.
///
/// When the last slice has been read, the stream is read on to its end, so a stream that checks
/// itself at the end (a [`crate::formats::gzip::GzipReader`] compares every member's CRC-32 and
/// length with its trailer) has checked every byte before the read that delivers the last slice
/// returns; an error found there is that read's error. Decompressed bytes after the voxels are
/// counted and reported as a warning.
pub struct StreamReader {
    info: VolumeInfo,
    stream: Box<dyn Read + Send>,
    decoder: Decoder,
    next_z: usize,
    scratch: Vec<u8>,
    lost: Lost,
    /// Bytes the stream held after the last voxel.
    trailing: u64,
}

impl StreamReader {
    /// `stream` must be positioned at the first voxel.
    pub fn new(
        path: &Path,
        grid: Grid,
        stream: Box<dyn Read + Send>,
        decoder: Decoder,
        format: &'static str,
    ) -> Result<StreamReader> {
        grid.validate(&path.display().to_string())?;
        Ok(StreamReader {
            info: VolumeInfo {
                grid,
                scalar: decoder.stored(),
                source_type: decoder.source,
                format,
                path: path.into(),
                orientation: None,
            },
            stream,
            decoder,
            next_z: 0,
            scratch: Vec::new(),
            lost: Lost::default(),
            trailing: 0,
        })
    }

    fn read_source(&mut self, bytes: usize) -> Result<()> {
        self.scratch.resize(bytes, 0);
        let mut filled = 0;
        while filled < bytes {
            match self.stream.read(&mut self.scratch[filled..]) {
                Ok(0) => {
                    let per_slice = self.info.grid.slice_voxels() * self.decoder.source.size();
                    let expected = self.info.grid.dims[2] as u64 * per_slice as u64;
                    let actual = self.next_z as u64 * per_slice as u64 + filled as u64;
                    return Err(VolumeError::Truncated {
                        path: self.info.path.clone(),
                        expected,
                        actual,
                    });
                }
                Ok(k) => filled += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(crate::formats::util::read_error(&self.info.path, e)),
            }
        }
        Ok(())
    }

    /// Reads the stream to its end after the last voxel (see the type's documentation).
    fn finish(&mut self) -> Result<()> {
        let mut buf = [0u8; 64 * 1024];
        loop {
            match self.stream.read(&mut buf) {
                Ok(0) => return Ok(()),
                Ok(k) => self.trailing += k as u64,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(crate::formats::util::read_error(&self.info.path, e)),
            }
        }
    }
}

impl VolumeReader for StreamReader {
    fn info(&self) -> &VolumeInfo {
        &self.info
    }

    fn read_slices(&mut self, z0: usize, dst: &mut [u8]) -> Result<()> {
        let n = check_request(&self.info, z0, dst)?;
        if z0 < self.next_z {
            return Err(VolumeError::Invalid(format!(
                "{}: compressed data is read front to back; slice {z0} was requested after slice {}",
                self.info.path.display(),
                self.next_z
            )));
        }
        let src_slice = self.info.grid.slice_voxels() * self.decoder.source.size();
        while self.next_z < z0 {
            self.read_source(src_slice)?;
            self.next_z += 1;
        }
        self.read_source(n * src_slice)?;
        let scratch = std::mem::take(&mut self.scratch);
        let first = (z0 * self.info.grid.slice_voxels()) as u64;
        let r = self
            .decoder
            .decode_at(&scratch, dst, &self.info.path, first);
        self.scratch = scratch;
        self.lost.add(&r?);
        self.next_z += n;
        if self.next_z == self.info.grid.dims[2] {
            self.finish()?;
        }
        Ok(())
    }

    fn warnings(&self) -> Vec<String> {
        let mut w = lost_warning(&self.info, &self.lost);
        if self.trailing > 0 {
            w.push(format!(
                "{}: the compressed data holds {} bytes after the voxels the header describes; \
                 they were ignored (check the header's sizes and type)",
                self.info.path.display(),
                self.trailing
            ));
        }
        w
    }
}

/// How to read a headerless raw file; every field but `dims` and `source_type` has a default.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLayout {
    pub dims: [usize; 3],
    #[serde(rename = "type")]
    pub source_type: SourceType,
    #[serde(default)]
    pub endian: Endian,
    #[serde(default = "unit3")]
    pub spacing: [f64; 3],
    #[serde(default)]
    pub origin: [f64; 3],
    /// Bytes to skip before the first voxel.
    #[serde(default)]
    pub offset: u64,
}

fn unit3() -> [f64; 3] {
    [1.0; 3]
}

impl RawLayout {
    pub fn new(dims: [usize; 3], source_type: SourceType) -> Self {
        RawLayout {
            dims,
            source_type,
            endian: Endian::Little,
            spacing: [1.0; 3],
            origin: [0.0; 3],
            offset: 0,
        }
    }

    pub fn grid(&self) -> Grid {
        Grid {
            dims: self.dims,
            spacing: self.spacing,
            origin: self.origin,
        }
    }

    /// The JSON sidecar of a raw file: `NAME.raw.json` (preferred) or `NAME.json`.
    pub fn sidecar_path(raw: &Path) -> Option<PathBuf> {
        let mut a = raw.as_os_str().to_owned();
        a.push(".json");
        let a = PathBuf::from(a);
        if a.exists() {
            return Some(a);
        }
        let b = raw.with_extension("json");
        (b != raw && b.exists()).then_some(b)
    }

    pub fn read_sidecar(path: &Path) -> Result<RawLayout> {
        let text = std::fs::read(path).map_err(|e| VolumeError::io(path, e))?;
        RawLayout::parse_sidecar(&text, path)
    }

    /// Parses the JSON of a sidecar; `path` names it in errors.
    pub fn parse_sidecar(text: &[u8], path: &Path) -> Result<RawLayout> {
        serde_json::from_slice(text).map_err(|e| {
            VolumeError::format(
                path,
                format!(
                    "not a valid raw sidecar ({e}); expected e.g. {{\"dims\":[256,256,128],\"type\":\"u16\",\"endian\":\"little\",\"spacing\":[1,1,1]}}"
                ),
            )
        })
    }

    pub fn write_sidecar(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).expect("layout serializes");
        std::fs::write(path, text).map_err(|e| VolumeError::io(path, e))
    }
}

/// Opens a raw file with an explicit layout. Raw voxels are mapped as they are, so a file named
/// `.gz` is refused rather than misread as voxels.
pub fn open_raw(path: &Path, layout: &RawLayout) -> Result<MappedReader> {
    open_raw_input(&Input::File(path.into()), layout)
}

fn open_raw_input(input: &Input, layout: &RawLayout) -> Result<MappedReader> {
    if crate::formats::util::named_gz(input.path()) {
        return Err(VolumeError::format(
            input.path(),
            "a raw file named .gz is compressed, and raw voxels are read as they are: gunzip it \
             first, or describe it with a detached NRRD header (NAME.nhdr with 'data file: NAME.gz' \
             and 'encoding: gzip'), which streams it",
        ));
    }
    MappedReader::from_input(
        input,
        layout.grid(),
        layout.offset,
        Decoder::new(layout.source_type, layout.endian),
        "raw",
    )
}

/// Options for [`open`]: a raw layout is needed for headerless files without a sidecar.
#[derive(Clone, Debug, Default)]
pub struct OpenOptions {
    pub raw: Option<RawLayout>,
}

/// Opens any supported volume: a raw file (with `options.raw` or a JSON sidecar), `.nrrd`/`.nhdr`,
/// `.nii`/`.nii.gz` (or a NIfTI-1 `.hdr`/`.img` pair), `.vtk`, or a directory of 2D slices.
pub fn open(path: &Path, options: &OpenOptions) -> Result<Box<dyn VolumeReader>> {
    if options.raw.is_none() {
        let meta = std::fs::metadata(path).map_err(|e| VolumeError::io(path, e))?;
        if meta.is_dir() {
            return crate::formats::open_slices(path);
        }
    }
    open_input(&Input::File(path.into()), options)
}

/// Opens a volume file held in memory, as [`open`] would open a file `name` with these bytes:
/// the format is chosen by `name`'s extension (gzip by content), and `options.raw` gives the
/// layout of a raw file (no sidecar is looked for). Formats that name other files are refused,
/// as the bytes are one file: detached NRRD headers (`data file:`), NIfTI `.hdr`/`.img` pairs and
/// slice directories. Nothing is read from the file system.
///
/// ```
/// use brickvol_volume::{open_memory, read_all, OpenOptions};
/// let mut bytes = b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 1 2\nencoding: raw\n\n".to_vec();
/// bytes.extend_from_slice(&[1, 2, 3, 4]);
/// let mut r = open_memory("scan.nrrd".as_ref(), bytes, &OpenOptions::default()).unwrap();
/// assert_eq!(read_all(r.as_mut()).unwrap(), [1, 2, 3, 4]);
/// ```
pub fn open_memory(
    name: &Path,
    bytes: impl Into<std::sync::Arc<[u8]>>,
    options: &OpenOptions,
) -> Result<Box<dyn VolumeReader>> {
    let input = Input::Memory {
        path: name.into(),
        bytes: bytes.into(),
    };
    open_input(&input, options)
}

fn open_input(input: &Input, options: &OpenOptions) -> Result<Box<dyn VolumeReader>> {
    let path = input.path();
    if let Some(layout) = &options.raw {
        return Ok(Box::new(open_raw_input(input, layout)?));
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if name.ends_with(".nrrd") || name.ends_with(".nhdr") {
        return crate::formats::nrrd::open_input(input);
    }
    if name.ends_with(".nii") || name.ends_with(".nii.gz") || name.ends_with(".hdr") {
        return crate::formats::nifti::open_input(input);
    }
    if name.ends_with(".img") || name.ends_with(".img.gz") {
        // The image half of a NIfTI-1 .hdr/.img pair: open it through its header.
        let orig = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        // ASCII lowercasing keeps byte lengths, so the stem has the same length in `orig`.
        let stem = &orig[..name.len() - if name.ends_with(".gz") { 7 } else { 4 }];
        let header = input.sibling(path.with_file_name(format!("{stem}.hdr")))?;
        if header.exists() {
            return crate::formats::nifti::open_input(&header);
        }
    }
    if name.ends_with(".vtk") {
        return crate::formats::vtk::open_input(input);
    }
    if !input.is_memory()
        && let Some(sidecar) = RawLayout::sidecar_path(path)
    {
        let layout = RawLayout::read_sidecar(&sidecar)?;
        return Ok(Box::new(open_raw_input(input, &layout)?));
    }
    Err(VolumeError::UnknownFormat { path: path.into() })
}

/// Reads a whole (small) volume into memory. For tests and tiny inputs only: everything that handles
/// real data streams slices instead.
pub fn read_all(reader: &mut dyn VolumeReader) -> Result<Vec<u8>> {
    let info = reader.info().clone();
    let bytes = info
        .grid
        .checked_bytes(info.scalar, &info.path.display().to_string())?;
    let bytes = usize::try_from(bytes)
        .map_err(|_| VolumeError::Invalid("volume too large to read into memory".into()))?;
    let mut out = vec![0u8; bytes];
    reader.read_slices(0, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_reads_with_sidecar_and_rejects_truncation() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v.raw");
        let vals: Vec<u16> = (0..2 * 3 * 4).map(|v| v * 1000).collect();
        let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
        std::fs::write(&path, &bytes).unwrap();
        let mut layout = RawLayout::new([2, 3, 4], SourceType::U16);
        layout.endian = Endian::Big;
        layout
            .write_sidecar(&dir.path().join("v.raw.json"))
            .unwrap();
        let mut r = open(&path, &OpenOptions::default()).unwrap();
        assert_eq!(r.info().scalar, ScalarType::U16);
        let mut slice = vec![0u8; 12];
        r.read_slices(2, &mut slice).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, u16>(&slice), &vals[12..18]);
        assert!(r.read_slices(4, &mut slice).is_err());
        let all = read_all(r.as_mut()).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, u16>(&all), &vals[..]);

        layout.dims = [2, 3, 5];
        let err = open_raw(&path, &layout).err().unwrap();
        assert!(matches!(err, VolumeError::Truncated { .. }), "{err}");
    }

    #[test]
    fn unknown_file_without_sidecar_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mystery.bin");
        std::fs::write(&path, [0u8; 8]).unwrap();
        let msg = open(&path, &OpenOptions::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            msg.contains("unknown format") && msg.contains("raw file needs its layout"),
            "{msg}"
        );
        assert!(
            !msg.contains("--"),
            "a library error names no CLI flag: {msg}"
        );
    }

    #[test]
    fn stream_reader_reads_front_to_back_only() {
        let data: Vec<u8> = (0..24u8).collect();
        let mut r = StreamReader::new(
            Path::new("mem"),
            Grid::new([2, 3, 4]),
            Box::new(std::io::Cursor::new(data.clone())),
            Decoder::new(SourceType::U8, Endian::Little),
            "test",
        )
        .unwrap();
        let mut s = vec![0u8; 6];
        r.read_slices(1, &mut s).unwrap();
        assert_eq!(s, &data[6..12]);
        assert!(r.read_slices(0, &mut s).is_err());
        r.read_slices(3, &mut s).unwrap();
        assert_eq!(s, &data[18..24]);
    }
}
