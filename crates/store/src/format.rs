//! Store format v1: the fixed-layout index records, the JSON manifest and the brick payload codec.
//!
//! This module is the single owner of the byte layout: the build constructs headers, records and
//! the manifest through it, and [`crate::Store::open`] validates them through it.
//!
//! A store is a directory `NAME.bvol/` with `manifest.json` (written last), `index.bin` (an
//! [`IndexHeader`] then one [`BrickRecord`] per brick, coarsest level first, Morton order inside a
//! level) and `data.bin` (a 16-byte header — magic, major, minor — then the payloads). Every
//! multi-byte field is little-endian. The major version changes exactly when the layout does; a
//! minor version adds optional side tables that older readers ignore.
//!
//! A payload is the brick's core plus apron, `(B + 2A)³` voxels of the store's type, x fastest,
//! optionally byte-shuffled ([`flags::SHUFFLED`]), then LZ4-compressed (lz4_flex block format) or
//! stored as is ([`flags::STORED`]); its xxh3-64 is in the record.

use std::mem::offset_of;

use bytemuck::{Pod, Zeroable};
use serde::{Deserialize, Serialize};

use brickvol_volume::{Grid, Orientation, ScalarType};

use crate::layout::{Layout, morton3};

/// The major version: changes exactly when the byte layout does.
pub const FORMAT_MAJOR: u32 = 1;
/// The minor version this code writes. 1.1 adds `histograms.bin`; 1.0 stores (without it) stay
/// readable, and 1.0 readers ignore the file. 1.2 adds the manifest's optional `orientation`
/// (written only when known; a 1.1 reader refuses a manifest that has one, as it refuses any
/// field it does not know).
pub const FORMAT_MINOR: u32 = 2;
/// The first 8 bytes of `index.bin`.
pub const INDEX_MAGIC: [u8; 8] = *b"BVOLIDX\0";
/// The first 8 bytes of `data.bin`.
pub const DATA_MAGIC: [u8; 8] = *b"BVOLDAT\0";
/// Bytes before the first payload in `data.bin`: magic, major, minor.
pub const DATA_HEADER_BYTES: u64 = 16;
/// The manifest's file name.
pub const MANIFEST_FILE: &str = "manifest.json";
/// The index's file name.
pub const INDEX_FILE: &str = "index.bin";
/// The payload file's name.
pub const DATA_FILE: &str = "data.bin";
/// The per-brick histogram table's name (format 1.1).
pub const HIST_FILE: &str = "histograms.bin";
/// The first 8 bytes of `histograms.bin`.
pub const HIST_MAGIC: [u8; 8] = *b"BVOLHST\0";
/// Bins of a brick's value histogram.
pub const HIST_BINS: usize = 64;
/// The one codec of format v1.
pub const CODEC_LZ4: &str = "lz4";
/// Bytes of an [`IndexHeader`].
pub const INDEX_HEADER_BYTES: usize = 64;
/// Bytes of a [`BrickRecord`].
pub const RECORD_BYTES: usize = 64;

/// The first 64 bytes of `index.bin`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct IndexHeader {
    /// 0: [`INDEX_MAGIC`].
    pub magic: [u8; 8],
    /// 8: [`FORMAT_MAJOR`].
    pub major: u32,
    /// 12: [`FORMAT_MINOR`].
    pub minor: u32,
    /// 16: `size_of::<BrickRecord>()`, so a reader can refuse a layout it does not know.
    pub record_size: u32,
    /// 20: number of levels.
    pub levels: u32,
    /// 24: number of records that follow.
    pub records: u64,
    /// 32: xxh3-64 of all record bytes.
    pub records_xxh3: u64,
    /// 40: reserved, zero.
    pub reserved: [u64; 3],
}
const _: () = {
    assert!(std::mem::size_of::<IndexHeader>() == INDEX_HEADER_BYTES);
    assert!(offset_of!(IndexHeader, magic) == 0);
    assert!(offset_of!(IndexHeader, major) == 8);
    assert!(offset_of!(IndexHeader, minor) == 12);
    assert!(offset_of!(IndexHeader, record_size) == 16);
    assert!(offset_of!(IndexHeader, levels) == 20);
    assert!(offset_of!(IndexHeader, records) == 24);
    assert!(offset_of!(IndexHeader, records_xxh3) == 32);
    assert!(offset_of!(IndexHeader, reserved) == 40);
};

/// The first 64 bytes of `histograms.bin` (format 1.1), followed by one row of [`HIST_BINS`] f32
/// counts per record of `index.bin`, in index order.
///
/// Row `i` counts the level-0 voxels under the *core* of record `i`'s brick (so a coarse brick's row
/// is the sum of its children's) in [`HIST_BINS`] equal bins over `[lo, hi]`, the volume's finite
/// value range: value `v` is in bin `floor((v − lo) / (hi − lo) · bins)`, the last bin closed. NaN
/// and ±Inf voxels are not counted. Level-0 rows are exact where an integer brick spans fewer than
/// 256 values and otherwise split fine bins of its own range in proportion; f32 counts are exact
/// below 2^24 per bin.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct HistHeader {
    /// 0: [`HIST_MAGIC`].
    pub magic: [u8; 8],
    /// 8: [`FORMAT_MAJOR`].
    pub major: u32,
    /// 12: the minor version that wrote it.
    pub minor: u32,
    /// 16: bins per row ([`HIST_BINS`]).
    pub bins: u32,
    /// 20: reserved, zero.
    pub reserved: u32,
    /// 24: rows (= records of `index.bin`).
    pub records: u64,
    /// 32: xxh3-64 of the whole `index.bin` this table belongs to.
    pub index_xxh3: u64,
    /// 40: xxh3-64 of the rows.
    pub body_xxh3: u64,
    /// 48: lower edge of bin 0.
    pub lo: f64,
    /// 56: upper edge of the last bin.
    pub hi: f64,
}
const _: () = {
    assert!(std::mem::size_of::<HistHeader>() == 64);
    assert!(offset_of!(HistHeader, magic) == 0);
    assert!(offset_of!(HistHeader, major) == 8);
    assert!(offset_of!(HistHeader, minor) == 12);
    assert!(offset_of!(HistHeader, bins) == 16);
    assert!(offset_of!(HistHeader, reserved) == 20);
    assert!(offset_of!(HistHeader, records) == 24);
    assert!(offset_of!(HistHeader, index_xxh3) == 32);
    assert!(offset_of!(HistHeader, body_xxh3) == 40);
    assert!(offset_of!(HistHeader, lo) == 48);
    assert!(offset_of!(HistHeader, hi) == 56);
};

impl HistHeader {
    /// The header of a table of `records` rows over `[lo, hi]`.
    pub fn new(records: u64, index_xxh3: u64, body_xxh3: u64, [lo, hi]: [f64; 2]) -> HistHeader {
        HistHeader {
            magic: HIST_MAGIC,
            major: FORMAT_MAJOR,
            minor: FORMAT_MINOR,
            bins: HIST_BINS as u32,
            reserved: 0,
            records,
            index_xxh3,
            body_xxh3,
            lo,
            hi,
        }
    }
}

/// Validates `histograms.bin` against the manifest: magic, version, bins, one row per record,
/// bound to this store's index, body checksum. Returns the header.
pub fn check_histograms(bytes: &[u8], manifest: &Manifest) -> Result<HistHeader, String> {
    if bytes.len() < 64 {
        return Err(format!("{HIST_FILE} is shorter than its header"));
    }
    let h: HistHeader = bytemuck::pod_read_unaligned(&bytes[..64]);
    if h.magic != HIST_MAGIC || h.major != FORMAT_MAJOR || h.bins as usize != HIST_BINS {
        return Err(format!(
            "{HIST_FILE} has a wrong magic, version or bin count"
        ));
    }
    let records = (manifest
        .index
        .bytes
        .saturating_sub(INDEX_HEADER_BYTES as u64))
        / RECORD_BYTES as u64;
    let want = records
        .checked_mul(HIST_BINS as u64 * 4)
        .and_then(|b| b.checked_add(64));
    if h.records != records || want != Some(bytes.len() as u64) {
        return Err(format!(
            "{HIST_FILE} has {} bytes for {} rows; the index has {records} records",
            bytes.len(),
            h.records
        ));
    }
    if hex64(h.index_xxh3) != manifest.index.xxh3 {
        return Err(format!("{HIST_FILE} belongs to another index"));
    }
    if xxhash_rust::xxh3::xxh3_64(&bytes[64..]) != h.body_xxh3 {
        return Err(format!("{HIST_FILE} fails its checksum: rebuild the store"));
    }
    Ok(h)
}

/// Flags of a [`BrickRecord`].
pub mod flags {
    /// Every payload voxel (core and apron) has the same bits: no payload is stored, the value is
    /// `uniform_value`.
    pub const UNIFORM: u32 = 1;
    /// Every voxel of the footprint is NaN (then min, max and the error bound are NaN).
    pub const ALL_NAN: u32 = 2;
    /// Some voxel of the footprint is NaN; min/max and the error bound ignore NaN voxels.
    pub const HAS_NAN: u32 = 4;
    /// Some voxel of the footprint is ±Inf.
    pub const HAS_INF: u32 = 8;
    /// The payload was byte-shuffled (all first bytes, then all second bytes, …) before LZ4.
    pub const SHUFFLED: u32 = 16;
    /// The payload is stored uncompressed because LZ4 did not make it smaller.
    pub const STORED: u32 = 32;
    /// Every flag format v1 defines; a record with others is refused.
    pub const KNOWN: u32 = UNIFORM | ALL_NAN | HAS_NAN | HAS_INF | SHUFFLED | STORED;
}

/// One brick of `index.bin`, read in place from the memory map (never deserialized).
///
/// `min`, `max` and `error_max` are over the brick's *footprint*: the level-0 voxels under its
/// payload (core plus apron), so culling by [min, max] at any level is conservative for every sample
/// and marching-cubes cell the payload can serve. `error_max` bounds |T_l(p) − T_0(p)| for every
/// point p of the payload region, where T_l is the trilinear interpolant of this level and T_0 that
/// of level 0 (proof sketch in `build/mod.rs`). f32 holds every u8/u16/i16 value exactly; bounds
/// are rounded up when they are converted to f32.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct BrickRecord {
    /// 0: byte offset of the payload in `data.bin` (0 when there is none).
    pub offset: u64,
    /// 8: xxh3-64 of the stored payload bytes (0 when there is none).
    pub checksum: u64,
    /// 16: stored payload length in bytes (0 for uniform bricks).
    pub length: u32,
    /// 20: [`flags`].
    pub flags: u32,
    /// 24: minimum over the footprint in level-0 data (NaN voxels ignored).
    pub min: f32,
    /// 28: maximum over the footprint in level-0 data.
    pub max: f32,
    /// 32: guaranteed upper bound of the absolute trilinear reconstruction error against level 0.
    pub error_max: f32,
    /// 36: root mean square of (level-0 voxel − the level-l voxel it was averaged into) over the
    /// footprint: a nearest-voxel RMS, not the trilinear one (measured 1.1–1.6× the RMS of
    /// |T_l − T_0| on CT data), 0 at level 0.
    pub error_rms: f32,
    /// 40: brick coordinates in this level's brick grid.
    pub coord: [u32; 3],
    /// 52: the level (0 = finest).
    pub level: u32,
    /// 56: the value of a [`flags::UNIFORM`] brick.
    pub uniform_value: f32,
    /// 60: reserved, zero.
    pub reserved: u32,
}
const _: () = {
    assert!(std::mem::size_of::<BrickRecord>() == RECORD_BYTES);
    assert!(offset_of!(BrickRecord, offset) == 0);
    assert!(offset_of!(BrickRecord, checksum) == 8);
    assert!(offset_of!(BrickRecord, length) == 16);
    assert!(offset_of!(BrickRecord, flags) == 20);
    assert!(offset_of!(BrickRecord, min) == 24);
    assert!(offset_of!(BrickRecord, max) == 28);
    assert!(offset_of!(BrickRecord, error_max) == 32);
    assert!(offset_of!(BrickRecord, error_rms) == 36);
    assert!(offset_of!(BrickRecord, coord) == 40);
    assert!(offset_of!(BrickRecord, level) == 52);
    assert!(offset_of!(BrickRecord, uniform_value) == 56);
    assert!(offset_of!(BrickRecord, reserved) == 60);
};

impl BrickRecord {
    /// A record of `level`, `coord` with every other field zero.
    pub fn empty(level: u32, coord: [u32; 3]) -> BrickRecord {
        BrickRecord {
            level,
            coord,
            ..Zeroable::zeroed()
        }
    }

    /// No payload stored: every voxel is `uniform_value`.
    pub fn is_uniform(&self) -> bool {
        self.flags & flags::UNIFORM != 0
    }

    /// Every footprint voxel is NaN.
    pub fn is_all_nan(&self) -> bool {
        self.flags & flags::ALL_NAN != 0
    }

    /// Some footprint voxel is NaN (or all are).
    pub fn has_nan(&self) -> bool {
        self.flags & (flags::HAS_NAN | flags::ALL_NAN) != 0
    }

    /// Some footprint voxel is ±Inf.
    pub fn has_inf(&self) -> bool {
        self.flags & flags::HAS_INF != 0
    }

    /// Whether some footprint voxel may equal `v`: `min ≤ v ≤ max`; a NaN `v` is in a brick that
    /// holds NaN voxels. Conservative at every level (min/max come from level 0).
    pub fn may_contain(&self, v: f32) -> bool {
        if v.is_nan() {
            return self.has_nan();
        }
        !self.is_all_nan() && self.min <= v && v <= self.max
    }

    /// Whether the footprint's value range meets `[lo, hi]` (NaN voxels are in no range; an empty
    /// or NaN interval meets nothing).
    pub fn overlaps(&self, lo: f32, hi: f32) -> bool {
        !self.is_all_nan() && lo <= hi && self.min <= hi && lo <= self.max
    }

    /// Whether an isosurface at `iso` may cross the brick under the rule inside = value ≥ iso:
    /// some footprint value is below `iso` and some at or above (`min < iso ≤ max`). NaN voxels
    /// are neither; a NaN `iso` crosses nothing.
    pub fn may_cross(&self, iso: f32) -> bool {
        !self.is_all_nan() && self.min < iso && iso <= self.max
    }

    /// The brick's key.
    pub fn key(&self) -> crate::BrickKey {
        crate::BrickKey::new(self.level, self.coord)
    }
}

/// Downsampling filter from one level to the next.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Filter {
    /// Box-filter mean of the existing 2×2×2 children, NaN children left out (all NaN gives NaN).
    /// Integer types round the mean to the nearest integer, ties away from zero (a mean of 2.5
    /// gives 3, −2.5 gives −3).
    #[default]
    Mean,
    /// Maximum of the children (for MIP: a coarse MIP never underestimates), NaN left out.
    Max,
}

/// One level of the octree as the manifest records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LevelInfo {
    /// The level, 0 = finest.
    pub level: u32,
    /// Voxels along x, y, z: `ceil(dims_{l-1} / 2)`.
    pub dims: [usize; 3],
    /// Bricks along x, y, z: `ceil(dims / brick)`.
    pub bricks: [usize; 3],
    /// Index of this level's first record in `index.bin`.
    pub first_record: u64,
    /// Number of records (bricks) of the level.
    pub records: u64,
    /// Bricks without payload (every voxel equal).
    pub uniform_bricks: u64,
    /// Stored payload bytes of the level.
    pub payload_bytes: u64,
    /// Largest finite per-brick error bound of the level (0 at level 0).
    pub error_max: f64,
    /// Bricks whose bound is infinite (their footprint holds ±Inf voxels).
    pub unbounded_bricks: u64,
}

/// Counts of level-0 values in 256 equal bins over `[min, max]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Histogram {
    /// Lower edge of bin 0.
    pub min: f64,
    /// Upper edge of the last bin.
    pub max: f64,
    /// Voxels per bin (NaN and ±Inf voxels are not counted).
    pub counts: Vec<u64>,
    /// Exact for integer types; for f32 binned through 65536 order-preserving buckets first, so a
    /// count may sit one bin off near bucket edges.
    pub exact: bool,
}

/// Size and checksum of a store file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FileInfo {
    /// Length in bytes.
    pub bytes: u64,
    /// xxh3-64, lower-case hex.
    pub xxh3: String,
}

/// `manifest.json`. Written last: a directory without a valid manifest is not a store.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always "brickvol".
    pub format: String,
    /// [`FORMAT_MAJOR`] of the writer.
    pub format_major: u32,
    /// [`FORMAT_MINOR`] of the writer.
    pub format_minor: u32,
    /// Version of the tool that built the store.
    pub tool_version: String,
    /// Voxels of level 0 along x, y, z.
    pub dims: [usize; 3],
    /// Voxel spacing of level 0 (world units).
    pub spacing: [f64; 3],
    /// World position of voxel (0, 0, 0).
    pub origin: [f64; 3],
    /// Where the voxel axes point in the patient (format 1.2; absent when unknown).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation: Option<Orientation>,
    /// The stored voxel type.
    #[serde(rename = "type")]
    pub scalar: ScalarType,
    /// The type the input held, when it was converted (e.g. "u32" read as f32).
    pub source_type: String,
    /// The input the store was built from.
    pub source: String,
    /// [min, max] of the finite level-0 values (null when no voxel is finite).
    pub value_range: Option<[f64; 2]>,
    /// Level-0 voxels that are NaN.
    pub nan_voxels: u64,
    /// Level-0 voxels that are ±Inf.
    pub inf_voxels: u64,
    /// Brick edge `B`.
    pub brick: usize,
    /// Apron `A`.
    pub apron: usize,
    /// The downsampling filter of the coarse levels.
    pub filter: Filter,
    /// The payload codec ([`CODEC_LZ4`]).
    pub codec: String,
    /// Whether multi-byte payloads were byte-shuffled before LZ4.
    pub shuffle: bool,
    /// The levels, finest first.
    pub levels: Vec<LevelInfo>,
    /// Histogram of level 0.
    pub histogram: Histogram,
    /// `index.bin`.
    pub index: FileInfo,
    /// `data.bin`.
    pub data: FileInfo,
    /// xxh3-64 of this manifest serialized with this field empty, so a flipped byte anywhere in
    /// the manifest is caught at open.
    pub manifest_xxh3: String,
}

impl Manifest {
    /// The level-0 grid.
    pub fn grid(&self) -> Grid {
        Grid {
            dims: self.dims,
            spacing: self.spacing,
            origin: self.origin,
        }
    }

    /// Voxels per payload edge: `brick + 2 · apron`.
    pub fn payload_edge(&self) -> usize {
        crate::layout::payload_edge(self.brick, self.apron)
    }

    /// Bytes of one decoded payload.
    pub fn payload_bytes(&self) -> usize {
        self.payload_edge().pow(3) * self.scalar.size()
    }

    /// Serializes with the self-checksum filled in.
    pub fn to_json_sealed(&self) -> String {
        let mut m = self.clone();
        m.manifest_xxh3 = hex64(xxhash_rust::xxh3::xxh3_64(m.unsealed_json().as_bytes()));
        serde_json::to_string_pretty(&m).expect("manifest serializes")
    }

    /// Recomputes the self-checksum; true when it matches.
    pub fn seal_matches(&self) -> bool {
        hex64(xxhash_rust::xxh3::xxh3_64(self.unsealed_json().as_bytes())) == self.manifest_xxh3
    }

    fn unsealed_json(&self) -> String {
        let mut m = self.clone();
        m.manifest_xxh3 = String::new();
        serde_json::to_string_pretty(&m).expect("manifest serializes")
    }

    /// Parses and validates a manifest: format name, major version, self-checksum, grid, brick
    /// layout, codec and level table. Returns the manifest and its [`Layout`]; the error says what
    /// is wrong.
    pub fn parse(text: &str) -> Result<(Manifest, Layout), String> {
        let m: Manifest = serde_json::from_str(text)
            .map_err(|e| format!("{MANIFEST_FILE} is not a valid manifest: {e}"))?;
        if m.format != "brickvol" {
            return Err(format!(
                "{MANIFEST_FILE} names format '{}', not 'brickvol'",
                m.format
            ));
        }
        if m.format_major != FORMAT_MAJOR {
            return Err(format!(
                "store format {}.{} is not readable by this version (format {FORMAT_MAJOR}); rebuild the store",
                m.format_major, m.format_minor
            ));
        }
        if !m.seal_matches() {
            return Err(format!(
                "{MANIFEST_FILE} fails its checksum: it was modified or damaged"
            ));
        }
        m.grid()
            .validate(MANIFEST_FILE)
            .map_err(|e| e.to_string())?;
        check_brick_layout(m.brick, m.apron)?;
        if m.codec != CODEC_LZ4 {
            return Err(format!(
                "{MANIFEST_FILE} names codec '{}'; format {FORMAT_MAJOR} stores '{CODEC_LZ4}'",
                m.codec
            ));
        }
        let layout = Layout::new(m.grid(), m.brick, m.apron, Some(m.levels.len().max(1)));
        if layout.level_count() != m.levels.len() {
            return Err(format!(
                "manifest lists {} levels; the dims give {}",
                m.levels.len(),
                layout.level_count()
            ));
        }
        // Records are grouped by level, coarsest first.
        let mut first = 0u64;
        for (l, shape) in layout.levels().iter().enumerate().rev() {
            let info = &m.levels[l];
            let n = shape.brick_count() as u64;
            if info.level as usize != l
                || info.dims != shape.dims
                || info.bricks != shape.bricks
                || info.first_record != first
                || info.records != n
            {
                return Err(format!(
                    "level {l} in the manifest does not match its dims: {:?} voxels in {:?} bricks \
                     from record {}, expected {:?} in {:?} from record {first}",
                    info.dims, info.bricks, info.first_record, shape.dims, shape.bricks
                ));
            }
            first += n;
        }
        Ok((m, layout))
    }
}

/// Checks a brick edge and apron: the edge a power of two from 4 to 256, the apron at most half of
/// it.
pub fn check_brick_layout(brick: usize, apron: usize) -> Result<(), String> {
    if !(4..=256).contains(&brick) || !brick.is_power_of_two() {
        return Err(format!(
            "brick edge {brick}: must be a power of two from 4 to 256 (64 is a good default)"
        ));
    }
    if apron > brick / 2 {
        return Err(format!(
            "apron {apron}: must be at most half the brick edge ({})",
            brick / 2
        ));
    }
    Ok(())
}

/// Lower-case hex of a 64-bit checksum, as the manifest writes it.
pub fn hex64(v: u64) -> String {
    format!("{v:016x}")
}

/// The 16 bytes `data.bin` starts with.
pub fn data_header() -> [u8; DATA_HEADER_BYTES as usize] {
    let mut h = [0u8; DATA_HEADER_BYTES as usize];
    h[..8].copy_from_slice(&DATA_MAGIC);
    h[8..12].copy_from_slice(&FORMAT_MAJOR.to_le_bytes());
    h[12..16].copy_from_slice(&FORMAT_MINOR.to_le_bytes());
    h
}

/// The bytes of `index.bin` for `records` in any order: sorted coarsest level first, Morton order
/// inside a level, behind their header.
pub fn index_bytes(levels: usize, mut records: Vec<BrickRecord>) -> Vec<u8> {
    records.sort_by_key(|r| (std::cmp::Reverse(r.level), morton3(r.coord)));
    let record_bytes: &[u8] = bytemuck::cast_slice(&records);
    let header = IndexHeader {
        magic: INDEX_MAGIC,
        major: FORMAT_MAJOR,
        minor: FORMAT_MINOR,
        record_size: RECORD_BYTES as u32,
        levels: levels as u32,
        records: records.len() as u64,
        records_xxh3: xxhash_rust::xxh3::xxh3_64(record_bytes),
        reserved: [0; 3],
    };
    let mut out = Vec::with_capacity(INDEX_HEADER_BYTES + record_bytes.len());
    out.extend_from_slice(bytemuck::bytes_of(&header));
    out.extend_from_slice(record_bytes);
    out
}

/// Validates `index.bin` against its manifest and layout and the length of `data.bin`: size,
/// checksums, header, and every record (level, coordinate, flags, payload inside `data.bin`, no
/// brick twice). Returns, per level, the record index of every brick in dense order (x fastest).
pub fn check_index(
    index: &[u8],
    manifest: &Manifest,
    layout: &Layout,
    data_len: u64,
) -> Result<Vec<Vec<u32>>, String> {
    if index.len() as u64 != manifest.index.bytes {
        return Err(format!(
            "{INDEX_FILE} has {} bytes, the manifest says {}: truncated or replaced",
            index.len(),
            manifest.index.bytes
        ));
    }
    if hex64(xxhash_rust::xxh3::xxh3_64(index)) != manifest.index.xxh3 {
        return Err(format!(
            "{INDEX_FILE} fails its checksum: the index is damaged; rebuild the store"
        ));
    }
    if index.len() < INDEX_HEADER_BYTES {
        return Err(format!("{INDEX_FILE} is shorter than its header"));
    }
    let header: IndexHeader = bytemuck::pod_read_unaligned(&index[..INDEX_HEADER_BYTES]);
    if header.magic != INDEX_MAGIC || header.major != FORMAT_MAJOR {
        return Err(format!("{INDEX_FILE} has a wrong magic or version"));
    }
    if header.record_size as usize != RECORD_BYTES {
        return Err(format!(
            "{INDEX_FILE} records are {} bytes, expected {RECORD_BYTES}",
            header.record_size
        ));
    }
    let expected: u64 = layout.levels().iter().map(|s| s.brick_count() as u64).sum();
    if header.records != expected
        || header.levels as usize != layout.level_count()
        || index.len() as u64 != INDEX_HEADER_BYTES as u64 + expected * RECORD_BYTES as u64
    {
        return Err(format!(
            "{INDEX_FILE} holds {} records of {} levels; the dims give {expected} of {}",
            header.records,
            header.levels,
            layout.level_count()
        ));
    }
    let body = &index[INDEX_HEADER_BYTES..];
    if xxhash_rust::xxh3::xxh3_64(body) != header.records_xxh3 {
        return Err(format!("{INDEX_FILE} records fail the header's checksum"));
    }
    let records: &[BrickRecord] = bytemuck::try_cast_slice(body)
        .map_err(|e| format!("{INDEX_FILE} records are misaligned: {e}"))?;
    let mut tables = Vec::with_capacity(layout.level_count());
    for (l, shape) in layout.levels().iter().enumerate() {
        let info = &manifest.levels[l];
        let mut table = vec![u32::MAX; shape.brick_count()];
        for ri in info.first_record..info.first_record + info.records {
            let r = &records[ri as usize];
            let where_ = || format!("index record {ri} (level {}, brick {:?})", r.level, r.coord);
            let slot = match shape.dense_index(r.coord) {
                Some(i) if r.level as usize == l => i,
                _ => return Err(format!("{} does not belong to level {l}", where_())),
            };
            if r.flags & !flags::KNOWN != 0 {
                return Err(format!("{} has unknown flags {:#x}", where_(), r.flags));
            }
            if r.is_uniform() != (r.length == 0) {
                return Err(format!(
                    "{}: uniform flag and payload length disagree",
                    where_()
                ));
            }
            if !r.is_uniform() {
                let end = r.offset.checked_add(r.length as u64);
                if r.offset < DATA_HEADER_BYTES || end.is_none_or(|e| e > data_len) {
                    return Err(format!(
                        "{}: payload {}+{} lies outside {DATA_FILE}",
                        where_(),
                        r.offset,
                        r.length
                    ));
                }
                if r.flags & flags::SHUFFLED != 0 && !manifest.shuffle {
                    return Err(format!(
                        "{}: shuffled payload in a store built without shuffle",
                        where_()
                    ));
                }
            }
            if table[slot] != u32::MAX {
                return Err(format!("{} appears twice", where_()));
            }
            table[slot] = ri as u32;
        }
        tables.push(table);
    }
    Ok(tables)
}

/// Checks the 16-byte header of `data.bin`.
pub fn check_data_header(data: &[u8], manifest: &Manifest) -> Result<(), String> {
    if data.len() as u64 != manifest.data.bytes {
        return Err(format!(
            "{DATA_FILE} has {} bytes, the manifest says {}: truncated or replaced",
            data.len(),
            manifest.data.bytes
        ));
    }
    if data.len() < DATA_HEADER_BYTES as usize
        || data[..8] != DATA_MAGIC
        || u32::from_le_bytes(data[8..12].try_into().expect("4 bytes")) != FORMAT_MAJOR
    {
        return Err(format!("{DATA_FILE} has a wrong magic or version"));
    }
    Ok(())
}

/// Payload codec: optional byte shuffle, then LZ4 block compression; stored raw when LZ4 does not
/// help. Decoding checks lengths, so a corrupt payload is an error, never garbage.
pub mod codec {
    /// Byte-shuffles `src` (elements of `size` bytes) into `dst`: byte 0 of every element, then
    /// byte 1, … Groups the similar high bytes of noisy 16-bit data, which LZ4 then finds.
    pub fn shuffle(src: &[u8], size: usize, dst: &mut [u8]) {
        let n = src.len() / size;
        if size == 2 {
            // Blocks of 32 elements as eight u64 words, split into even and odd bytes with
            // shifts and masks (SWAR): 2.5× the speed of a byte loop on baseline x86-64.
            let (a, b) = dst.split_at_mut(n);
            let blocks = n / 32;
            for ((s, lo), hi) in src
                .chunks_exact(64)
                .zip(a.chunks_exact_mut(32))
                .zip(b.chunks_exact_mut(32))
            {
                let w: [u64; 8] = std::array::from_fn(|k| {
                    u64::from_le_bytes(s[8 * k..8 * k + 8].try_into().expect("8 bytes"))
                });
                for k in 0..4 {
                    let (x, y) = (w[2 * k], w[2 * k + 1]);
                    let l = even_bytes(x) | (even_bytes(y) << 32);
                    let h = even_bytes(x >> 8) | (even_bytes(y >> 8) << 32);
                    lo[8 * k..8 * k + 8].copy_from_slice(&l.to_le_bytes());
                    hi[8 * k..8 * k + 8].copy_from_slice(&h.to_le_bytes());
                }
            }
            for i in blocks * 32..n {
                a[i] = src[2 * i];
                b[i] = src[2 * i + 1];
            }
            return;
        }
        for (i, elem) in src.chunks_exact(size).enumerate() {
            for (b, &byte) in elem.iter().enumerate() {
                dst[b * n + i] = byte;
            }
        }
    }

    /// Bytes 0, 2, 4, 6 of a little-endian word, packed into its low 32 bits.
    #[inline(always)]
    fn even_bytes(x: u64) -> u64 {
        let x = x & 0x00FF_00FF_00FF_00FF;
        let x = (x | (x >> 8)) & 0x0000_FFFF_0000_FFFF;
        (x | (x >> 16)) & 0xFFFF_FFFF
    }

    /// Reverses [`shuffle`].
    pub fn unshuffle(src: &[u8], size: usize, dst: &mut [u8]) {
        let n = src.len() / size;
        if size == 2 {
            let (a, b) = src.split_at(n);
            let blocks = n / 16;
            for ((d, lo), hi) in dst
                .chunks_exact_mut(32)
                .zip(a.chunks_exact(16))
                .zip(b.chunks_exact(16))
            {
                for k in 0..16 {
                    d[2 * k] = lo[k];
                    d[2 * k + 1] = hi[k];
                }
            }
            for i in blocks * 16..n {
                dst[2 * i] = a[i];
                dst[2 * i + 1] = b[i];
            }
            return;
        }
        for (i, elem) in dst.chunks_exact_mut(size).enumerate() {
            for (b, byte) in elem.iter_mut().enumerate() {
                *byte = src[b * n + i];
            }
        }
    }

    /// Encodes `raw` into `out` (cleared first); returns whether the result is LZ4 (false: stored).
    /// `scratch` is reused between calls.
    pub fn encode(
        raw: &[u8],
        size: usize,
        shuffle_bytes: bool,
        scratch: &mut Vec<u8>,
        out: &mut Vec<u8>,
    ) -> bool {
        // `scratch` holds the shuffled input and LZ4 writes straight into `out` (a reused buffer is
        // zero-filled from its previous, compressed length up to the worst case: cheaper than the
        // copy out of a scratch buffer it replaces).
        let max = lz4_flex::block::get_maximum_output_size(raw.len());
        let input: &[u8] = if shuffle_bytes && size > 1 {
            if scratch.len() < raw.len() {
                scratch.resize(raw.len(), 0);
            }
            shuffle(raw, size, &mut scratch[..raw.len()]);
            &scratch[..raw.len()]
        } else {
            raw
        };
        out.resize(max, 0);
        let n = lz4_flex::block::compress_into(input, out)
            .expect("output sized by get_maximum_output_size");
        if n < input.len() {
            out.truncate(n);
            true
        } else {
            out.clear();
            out.extend_from_slice(input);
            false
        }
    }

    /// Decodes a payload into `dst` (exactly the decoded size).
    pub fn decode(
        stored: &[u8],
        size: usize,
        shuffled: bool,
        lz4: bool,
        scratch: &mut Vec<u8>,
        dst: &mut [u8],
    ) -> Result<(), String> {
        let target: &mut [u8] = if shuffled && size > 1 {
            scratch.resize(dst.len(), 0);
            scratch
        } else {
            &mut *dst
        };
        if lz4 {
            let n = lz4_flex::block::decompress_into(stored, target)
                .map_err(|e| format!("LZ4 payload does not decode: {e}"))?;
            if n != target.len() {
                return Err(format!(
                    "payload decodes to {n} bytes, expected {}",
                    target.len()
                ));
            }
        } else {
            if stored.len() != target.len() {
                return Err(format!(
                    "stored payload has {} bytes, expected {}",
                    stored.len(),
                    target.len()
                ));
            }
            target.copy_from_slice(stored);
        }
        if shuffled && size > 1 {
            unshuffle(scratch, size, dst);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shuffle_writes_byte_planes() {
        // The format: byte b of element i goes to b·n + i. Lengths around the block sizes.
        for size in [2usize, 4] {
            for n in [0usize, 1, 15, 16, 31, 32, 33, 63, 64, 65, 100, 1000] {
                let src: Vec<u8> = (0..n * size).map(|i| (i * 131 % 251) as u8).collect();
                let mut dst = vec![0u8; src.len()];
                codec::shuffle(&src, size, &mut dst);
                for i in 0..n {
                    for b in 0..size {
                        assert_eq!(dst[b * n + i], src[i * size + b], "size {size} n {n}");
                    }
                }
                let mut back = vec![0u8; src.len()];
                codec::unshuffle(&dst, size, &mut back);
                assert_eq!(back, src);
            }
        }
    }

    #[test]
    fn codec_round_trips_shuffled_and_stored() {
        let raw: Vec<u8> = (0..4000u32)
            .flat_map(|v| ((v * 7919) as u16).to_le_bytes())
            .collect();
        for shuffle in [false, true] {
            let (mut scratch, mut out) = (Vec::new(), Vec::new());
            let lz4 = codec::encode(&raw, 2, shuffle, &mut scratch, &mut out);
            let mut back = vec![0u8; raw.len()];
            codec::decode(&out, 2, shuffle, lz4, &mut scratch, &mut back).unwrap();
            assert_eq!(back, raw);
            // A truncated payload is an error, not garbage.
            if lz4 {
                assert!(
                    codec::decode(
                        &out[..out.len() / 2],
                        2,
                        shuffle,
                        lz4,
                        &mut scratch,
                        &mut back
                    )
                    .is_err()
                );
            }
        }
    }

    #[test]
    fn manifest_seal_detects_changes() {
        let m = Manifest {
            format: "brickvol".into(),
            format_major: 1,
            format_minor: 0,
            tool_version: "t".into(),
            dims: [1, 2, 3],
            spacing: [0.5, 0.5, 1.0],
            origin: [0.0; 3],
            orientation: None,
            scalar: ScalarType::U8,
            source_type: "u8".into(),
            source: "x".into(),
            value_range: Some([0.0, 1.0]),
            nan_voxels: 0,
            inf_voxels: 0,
            brick: 8,
            apron: 1,
            filter: Filter::Mean,
            codec: "lz4".into(),
            shuffle: true,
            levels: vec![],
            histogram: Histogram {
                min: 0.0,
                max: 1.0,
                counts: vec![0; 256],
                exact: true,
            },
            index: FileInfo {
                bytes: 0,
                xxh3: hex64(0),
            },
            data: FileInfo {
                bytes: 0,
                xxh3: hex64(0),
            },
            manifest_xxh3: String::new(),
        };
        let text = m.to_json_sealed();
        let back: Manifest = serde_json::from_str(&text).unwrap();
        assert!(back.seal_matches());
        let tampered: Manifest = serde_json::from_str(&text.replace("0.5", "0.4")).unwrap();
        assert!(!tampered.seal_matches());
    }
}
