//! `Store`: a built store opened read-only, validated, with bricks decoded through the cache.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use brickvol_volume::{Region, Scalar, ScalarType, with_scalar};
use memmap2::Mmap;

use crate::buf::AlignedBuf;
use crate::cache::BrickCache;
use crate::error::{Result, StoreError};
use crate::format::{
    BrickRecord, DATA_FILE, DATA_HEADER_BYTES, DATA_MAGIC, FORMAT_MAJOR, INDEX_FILE, INDEX_MAGIC,
    IndexHeader, LevelInfo, MANIFEST_FILE, Manifest, codec, flags, hex64, level_shapes,
};

/// A brick's identity: level and brick coordinate in that level's brick grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BrickKey {
    pub level: u32,
    pub coord: [u32; 3],
}

impl BrickKey {
    pub fn new(level: u32, coord: [u32; 3]) -> Self {
        BrickKey { level, coord }
    }

    /// The 8 (or fewer at the border) children one level finer.
    pub fn children(&self, finer_bricks: [usize; 3]) -> Vec<BrickKey> {
        let mut out = Vec::with_capacity(8);
        if self.level == 0 {
            return out;
        }
        for dz in 0..2 {
            for dy in 0..2 {
                for dx in 0..2 {
                    let c = [
                        2 * self.coord[0] + dx,
                        2 * self.coord[1] + dy,
                        2 * self.coord[2] + dz,
                    ];
                    if (0..3).all(|a| (c[a] as usize) < finer_bricks[a]) {
                        out.push(BrickKey::new(self.level - 1, c));
                    }
                }
            }
        }
        out
    }
}

/// The voxels of one decoded brick payload: `(B + 2A)³` values, x fastest, in the store's type.
#[derive(Debug)]
pub enum BrickData {
    /// Every voxel has this value (no payload stored). An f32 holds every u8/u16/i16 value exactly
    /// and, for f32 stores, the voxel's exact bits (signalling NaNs included), so it is never
    /// converted through f64 on the way to a region.
    Uniform(f32),
    Voxels(AlignedBuf),
}

/// A decoded brick, shared through the cache.
#[derive(Debug)]
pub struct Brick {
    pub key: BrickKey,
    pub scalar: ScalarType,
    /// Voxels per payload edge, `B + 2A`.
    pub edge: usize,
    pub data: BrickData,
}

impl Brick {
    /// Bytes this brick keeps resident.
    pub fn bytes(&self) -> usize {
        match &self.data {
            BrickData::Uniform(_) => 64,
            BrickData::Voxels(b) => b.len() + 64,
        }
    }

    /// The payload as `T`; `None` for a uniform brick. Panics if `T` is not the store's type.
    pub fn voxels<T: Scalar>(&self) -> Option<&[T]> {
        assert_eq!(T::TYPE, self.scalar, "brick holds {} voxels", self.scalar);
        match &self.data {
            BrickData::Uniform(_) => None,
            BrickData::Voxels(b) => Some(b.cast()),
        }
    }

    /// Payload voxel `(i, j, k)` (payload coordinates, 0..edge) as f64.
    #[inline]
    pub fn value(&self, i: usize, j: usize, k: usize) -> f64 {
        match &self.data {
            BrickData::Uniform(v) => *v as f64,
            BrickData::Voxels(b) => {
                let idx = (k * self.edge + j) * self.edge + i;
                with_scalar!(self.scalar, T => b.cast::<T>()[idx].to_f64())
            }
        }
    }
}

/// Options for [`Store::open_with`].
#[derive(Clone, Debug)]
pub struct StoreOptions {
    /// Byte budget of the brick cache. Default 256 MiB.
    pub cache_bytes: u64,
}

impl Default for StoreOptions {
    fn default() -> Self {
        StoreOptions {
            cache_bytes: 256 << 20,
        }
    }
}

struct LevelLookup {
    info: LevelInfo,
    /// Record index (into the whole index) for each brick, x fastest.
    table: Vec<u32>,
}

/// A store opened read-only. Shareable across threads (`Arc<Store>`).
pub struct Store {
    path: PathBuf,
    manifest: Manifest,
    index: Mmap,
    data: Mmap,
    levels: Vec<LevelLookup>,
    cache: BrickCache,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

const MAX_MANIFEST_BYTES: u64 = 64 << 20;

impl Store {
    pub fn open(path: &Path) -> Result<Store> {
        Store::open_with(path, &StoreOptions::default())
    }

    /// Opens and validates a store: manifest (format, version, self-checksum, level shapes), index
    /// (size, checksum, header, every record's position, flags and payload bounds) and data size.
    /// Payload checksums are checked when a brick is first decoded.
    pub fn open_with(path: &Path, options: &StoreOptions) -> Result<Store> {
        let corrupt = |m: String| StoreError::corrupt(path, m);
        // A build's working directory never opens, however it is spelled: the canonical path
        // also catches `X.partial/.` and symbolic links to `X.partial`.
        let canonical = std::fs::canonicalize(path).map_err(|e| StoreError::io(path, e))?;
        let partial = |p: &Path| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().ends_with(".partial"))
        };
        if partial(&canonical)
            || path
                .to_string_lossy()
                .trim_end_matches('/')
                .ends_with(".partial")
        {
            return Err(corrupt("this is the working directory of an unfinished or failed build, not a store; rebuild it".into()));
        }
        if !canonical.is_dir() {
            return Err(corrupt(
                "not a directory: a store is a directory (NAME.bvol) holding manifest.json, index.bin and data.bin".into(),
            ));
        }
        let mpath = path.join(MANIFEST_FILE);
        let mfile = open_regular(&mpath).map_err(|e| match e {
            Missing => corrupt(format!(
                "no {MANIFEST_FILE}: not a brickvol store (or its build did not finish)"
            )),
            e => e.into_error(&mpath),
        })?;
        let mlen = mfile
            .metadata()
            .map_err(|e| StoreError::io(&mpath, e))?
            .len();
        let too_big = || {
            corrupt(format!(
                "{MANIFEST_FILE} is over {MAX_MANIFEST_BYTES} bytes; a manifest is a few KB, this one is damaged"
            ))
        };
        if mlen > MAX_MANIFEST_BYTES {
            return Err(too_big());
        }
        // Bounded even if the file grows (or lies about its size) while it is read.
        let mut bytes = Vec::with_capacity(mlen as usize);
        std::io::Read::read_to_end(
            &mut std::io::Read::take(&mfile, MAX_MANIFEST_BYTES + 1),
            &mut bytes,
        )
        .map_err(|e| StoreError::io(&mpath, e))?;
        if bytes.len() as u64 > MAX_MANIFEST_BYTES {
            return Err(too_big());
        }
        let text = String::from_utf8(bytes)
            .map_err(|_| corrupt(format!("{MANIFEST_FILE} is not UTF-8 text: it is damaged")))?;
        let manifest: Manifest = serde_json::from_str(&text)
            .map_err(|e| corrupt(format!("{MANIFEST_FILE} is not a valid manifest: {e}")))?;
        if manifest.format != "brickvol" {
            return Err(corrupt(format!(
                "{MANIFEST_FILE} names format '{}', not 'brickvol'",
                manifest.format
            )));
        }
        if manifest.format_major != FORMAT_MAJOR {
            return Err(corrupt(format!(
                "store format {}.{} is not readable by this version (format {FORMAT_MAJOR}); rebuild the store",
                manifest.format_major, manifest.format_minor
            )));
        }
        if !manifest.seal_matches() {
            return Err(corrupt(format!(
                "{MANIFEST_FILE} fails its checksum: it was modified or damaged"
            )));
        }
        manifest.grid().validate(&mpath.display().to_string())?;
        let b = manifest.brick;
        if !(4..=256).contains(&b) || !b.is_power_of_two() || manifest.apron > b / 2 {
            return Err(corrupt(format!(
                "brick {b} / apron {} is not a valid layout",
                manifest.apron
            )));
        }
        let shapes = level_shapes(manifest.dims, b, Some(manifest.levels.len().max(1)));
        if shapes.len() != manifest.levels.len() {
            return Err(corrupt(format!(
                "manifest lists {} levels; the dims give {}",
                manifest.levels.len(),
                shapes.len()
            )));
        }

        let index_path = path.join(INDEX_FILE);
        let index = map_file(&index_path)?;
        if index.len() as u64 != manifest.index.bytes {
            return Err(corrupt(format!(
                "{INDEX_FILE} has {} bytes, the manifest says {}: truncated or replaced",
                index.len(),
                manifest.index.bytes
            )));
        }
        if hex64(xxhash_rust::xxh3::xxh3_64(&index)) != manifest.index.xxh3 {
            return Err(corrupt(format!(
                "{INDEX_FILE} fails its checksum: the index is damaged; rebuild the store"
            )));
        }
        if index.len() < 64 {
            return Err(corrupt(format!("{INDEX_FILE} is shorter than its header")));
        }
        let header: IndexHeader = bytemuck::pod_read_unaligned(&index[..64]);
        if header.magic != INDEX_MAGIC || header.major != FORMAT_MAJOR {
            return Err(corrupt(format!(
                "{INDEX_FILE} has a wrong magic or version"
            )));
        }
        if header.record_size as usize != std::mem::size_of::<BrickRecord>() {
            return Err(corrupt(format!(
                "{INDEX_FILE} records are {} bytes, expected 64",
                header.record_size
            )));
        }
        let expected_records: u64 = shapes
            .iter()
            .map(|(_, b)| (b[0] * b[1] * b[2]) as u64)
            .sum();
        if header.records != expected_records || index.len() as u64 != 64 + expected_records * 64 {
            return Err(corrupt(format!(
                "{INDEX_FILE} holds {} records; the dims give {expected_records}",
                header.records
            )));
        }

        let data_path = path.join(DATA_FILE);
        let data = map_file(&data_path)?;
        if data.len() as u64 != manifest.data.bytes {
            return Err(corrupt(format!(
                "{DATA_FILE} has {} bytes, the manifest says {}: truncated or replaced",
                data.len(),
                manifest.data.bytes
            )));
        }
        if data.len() < DATA_HEADER_BYTES as usize || data[..8] != DATA_MAGIC {
            return Err(corrupt(format!("{DATA_FILE} has a wrong magic")));
        }

        let records: &[BrickRecord] = bytemuck::try_cast_slice(&index[64..])
            .map_err(|e| corrupt(format!("{INDEX_FILE} records are misaligned: {e}")))?;
        let mut levels = Vec::with_capacity(shapes.len());
        let mut first = 0u64;
        for (l, ((dims, bricks), info)) in shapes.iter().zip(&manifest.levels).enumerate().rev() {
            let _ = l;
            if info.dims != *dims || info.bricks != *bricks || info.first_record != first {
                return Err(corrupt(format!(
                    "level {} shape in the manifest does not match its dims",
                    info.level
                )));
            }
            let n = (bricks[0] * bricks[1] * bricks[2]) as u64;
            if info.records != n {
                return Err(corrupt(format!(
                    "level {} lists {} records for {n} bricks",
                    info.level, info.records
                )));
            }
            let mut table = vec![u32::MAX; n as usize];
            for ri in first..first + n {
                let r = &records[ri as usize];
                let where_ =
                    || format!("index record {ri} (level {}, brick {:?})", r.level, r.coord);
                if r.level as usize != info.level as usize
                    || (0..3).any(|a| r.coord[a] as usize >= bricks[a])
                {
                    return Err(corrupt(format!(
                        "{} does not belong to level {}",
                        where_(),
                        info.level
                    )));
                }
                if r.flags & !flags::KNOWN != 0 {
                    return Err(corrupt(format!(
                        "{} has unknown flags {:#x}",
                        where_(),
                        r.flags
                    )));
                }
                let uniform = r.flags & flags::UNIFORM != 0;
                if uniform != (r.length == 0) {
                    return Err(corrupt(format!(
                        "{}: uniform flag and payload length disagree",
                        where_()
                    )));
                }
                if !uniform {
                    let end = r.offset.checked_add(r.length as u64);
                    if r.offset < DATA_HEADER_BYTES || end.is_none_or(|e| e > data.len() as u64) {
                        return Err(corrupt(format!(
                            "{}: payload {}+{} lies outside {DATA_FILE}",
                            where_(),
                            r.offset,
                            r.length
                        )));
                    }
                }
                let slot = &mut table[(r.coord[2] as usize * bricks[1] + r.coord[1] as usize)
                    * bricks[0]
                    + r.coord[0] as usize];
                if *slot != u32::MAX {
                    return Err(corrupt(format!("{} appears twice", where_())));
                }
                *slot = ri as u32;
            }
            levels.push(LevelLookup {
                info: info.clone(),
                table,
            });
            first += n;
        }
        levels.sort_by_key(|l| l.info.level);
        Ok(Store {
            path: path.to_path_buf(),
            manifest,
            index,
            data,
            levels,
            cache: BrickCache::new(options.cache_bytes),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    pub fn scalar(&self) -> ScalarType {
        self.manifest.scalar
    }

    pub fn brick_size(&self) -> usize {
        self.manifest.brick
    }

    pub fn apron(&self) -> usize {
        self.manifest.apron
    }

    pub fn level_count(&self) -> usize {
        self.levels.len()
    }

    /// Level `l`'s shape; panics when out of range (see [`Store::level_count`]).
    pub fn level(&self, l: usize) -> &LevelInfo {
        &self.levels[l].info
    }

    fn check_level(&self, l: usize) -> Result<&LevelLookup> {
        self.levels.get(l).ok_or_else(|| {
            StoreError::Invalid(format!(
                "level {l} does not exist; this store has levels 0..={}",
                self.levels.len() - 1
            ))
        })
    }

    /// All records, in file order (coarsest level first, Morton order inside a level).
    pub fn records(&self) -> &[BrickRecord] {
        bytemuck::cast_slice(&self.index[64..])
    }

    /// The record of a brick, if it exists.
    pub fn record(&self, key: BrickKey) -> Option<&BrickRecord> {
        let lv = self.levels.get(key.level as usize)?;
        let b = lv.info.bricks;
        if (0..3).any(|a| key.coord[a] as usize >= b[a]) {
            return None;
        }
        let i = lv.table
            [(key.coord[2] as usize * b[1] + key.coord[1] as usize) * b[0] + key.coord[0] as usize];
        self.records().get(i as usize)
    }

    pub fn cache(&self) -> &BrickCache {
        &self.cache
    }

    /// The stored payload bytes of a brick (empty for uniform bricks); bounds were checked at open.
    pub fn payload_bytes(&self, rec: &BrickRecord) -> &[u8] {
        &self.data[rec.offset as usize..rec.offset as usize + rec.length as usize]
    }

    /// Decodes a brick without the cache, verifying its checksum.
    pub fn decode(&self, key: BrickKey) -> Result<Brick> {
        let rec = *self.record(key).ok_or_else(|| {
            StoreError::Invalid(format!(
                "brick {:?} at level {} does not exist",
                key.coord, key.level
            ))
        })?;
        let edge = self.manifest.payload_edge();
        let bad = |message: String| StoreError::BadBrick {
            path: self.path.clone(),
            level: key.level,
            x: key.coord[0],
            y: key.coord[1],
            z: key.coord[2],
            message,
        };
        if rec.is_uniform() {
            return Ok(Brick {
                key,
                scalar: self.scalar(),
                edge,
                data: BrickData::Uniform(rec.uniform_value),
            });
        }
        let stored = self.payload_bytes(&rec);
        if xxhash_rust::xxh3::xxh3_64(stored) != rec.checksum {
            return Err(bad("payload fails its checksum".into()));
        }
        let mut buf = AlignedBuf::zeroed(self.manifest.payload_bytes());
        let mut scratch = Vec::new();
        codec::decode(
            stored,
            self.scalar().size(),
            rec.flags & flags::SHUFFLED != 0,
            rec.flags & flags::STORED == 0,
            &mut scratch,
            buf.bytes_mut(),
        )
        .map_err(bad)?;
        Ok(Brick {
            key,
            scalar: self.scalar(),
            edge,
            data: BrickData::Voxels(buf),
        })
    }

    /// A brick through the cache: resident, or decoded and inserted.
    pub fn brick(&self, key: BrickKey) -> Result<Arc<Brick>> {
        if let Some(b) = self.cache.get(&key) {
            return Ok(b);
        }
        let b = Arc::new(self.decode(key)?);
        Ok(self.cache.insert(key, b))
    }

    /// Reads `region` of level `level` into `dst` (stored type, native order, x fastest).
    /// Decodes each overlapping brick once; `use_cache` false bypasses the cache (for full scans).
    pub fn read_region_into(
        &self,
        level: usize,
        region: Region,
        dst: &mut [u8],
        use_cache: bool,
    ) -> Result<()> {
        let lv = self.check_level(level)?;
        region.validate_within(lv.info.dims)?;
        let size = self.scalar().size();
        let rd = region.dims();
        let need = rd[0]
            .checked_mul(rd[1])
            .and_then(|v| v.checked_mul(rd[2]))
            .and_then(|v| v.checked_mul(size));
        if need != Some(dst.len()) {
            return Err(StoreError::Invalid(format!(
                "region {:?} needs {:?} bytes, buffer has {}",
                rd,
                need,
                dst.len()
            )));
        }
        let (b, a, edge) = (
            self.brick_size(),
            self.apron(),
            self.manifest.payload_edge(),
        );
        let blo = region.lo.map(|v| v / b);
        let bhi = region.hi.map(|v| (v - 1) / b);
        for bz in blo[2]..=bhi[2] {
            for by in blo[1]..=bhi[1] {
                for bx in blo[0]..=bhi[0] {
                    let key = BrickKey::new(level as u32, [bx as u32, by as u32, bz as u32]);
                    let brick = if use_cache {
                        self.brick(key)?
                    } else {
                        Arc::new(self.decode(key)?)
                    };
                    let c = [bx, by, bz];
                    let lo: [usize; 3] = std::array::from_fn(|i| region.lo[i].max(c[i] * b));
                    let hi: [usize; 3] = std::array::from_fn(|i| region.hi[i].min((c[i] + 1) * b));
                    let run = (hi[0] - lo[0]) * size;
                    for z in lo[2]..hi[2] {
                        for y in lo[1]..hi[1] {
                            let d = (((z - region.lo[2]) * rd[1] + (y - region.lo[1])) * rd[0]
                                + (lo[0] - region.lo[0]))
                                * size;
                            let out = &mut dst[d..d + run];
                            match &brick.data {
                                BrickData::Uniform(v) => with_scalar!(self.scalar(), T => {
                                    let t = uniform_voxel::<T>(*v);
                                    for o in out.chunks_exact_mut(size) {
                                        o.copy_from_slice(bytemuck::bytes_of(&t));
                                    }
                                }),
                                BrickData::Voxels(buf) => {
                                    let (pk, pj, pi) =
                                        (z - c[2] * b + a, y - c[1] * b + a, lo[0] - c[0] * b + a);
                                    let s = ((pk * edge + pj) * edge + pi) * size;
                                    out.copy_from_slice(&buf.bytes()[s..s + run]);
                                }
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// Reads a region as `T` (which must be the store's type).
    pub fn read_region<T: Scalar>(&self, level: usize, region: Region) -> Result<Vec<T>> {
        if T::TYPE != self.scalar() {
            return Err(StoreError::Invalid(format!(
                "store holds {}, not {}",
                self.scalar(),
                T::TYPE
            )));
        }
        region.validate_within(self.check_level(level)?.info.dims)?;
        let n = region.dims().iter().product::<usize>();
        let mut out = vec![T::from_f64(0.0); n];
        self.read_region_into(level, region, bytemuck::cast_slice_mut(&mut out), true)?;
        Ok(out)
    }

    /// Streams a whole level (or a region of it) as z-slabs of at most one brick row, calling
    /// `sink(z0, bytes)` for each; memory is one slab, never the level.
    pub fn for_each_slab(
        &self,
        level: usize,
        region: Region,
        mut sink: impl FnMut(usize, &[u8]) -> Result<()>,
    ) -> Result<()> {
        let lv = self.check_level(level)?;
        region.validate_within(lv.info.dims)?;
        let b = self.brick_size();
        let rd = region.dims();
        let slice_bytes = rd[0] * rd[1] * self.scalar().size();
        let mut buf = Vec::new();
        let mut z = region.lo[2];
        while z < region.hi[2] {
            let z1 = ((z / b + 1) * b).min(region.hi[2]);
            let slab = Region::new(
                [region.lo[0], region.lo[1], z],
                [region.hi[0], region.hi[1], z1],
            );
            buf.resize(slice_bytes * (z1 - z), 0);
            self.read_region_into(level, slab, &mut buf, false)?;
            sink(z, &buf)?;
            z = z1;
        }
        Ok(())
    }
}

/// The voxel of a uniform brick in the store's type: the f32 bits themselves for f32 stores, the
/// (exactly representable) integer otherwise.
fn uniform_voxel<T: Scalar>(v: f32) -> T {
    if T::TYPE == ScalarType::F32 {
        bytemuck::cast_slice::<f32, T>(std::slice::from_ref(&v))[0]
    } else {
        T::from_f64(v as f64)
    }
}

fn map_file(path: &Path) -> Result<Mmap> {
    let f = open_regular(path).map_err(|e| match e {
        Missing => StoreError::corrupt(path, "missing: the store is incomplete"),
        e => e.into_error(path),
    })?;
    crate::mmap::map_readonly(&f).map_err(|e| StoreError::io(path, e))
}

/// Why [`open_regular`] refused a store file.
enum OpenError {
    Missing,
    NotRegular(&'static str),
    Io(std::io::Error),
}
use OpenError::Missing;

impl OpenError {
    fn into_error(self, path: &Path) -> StoreError {
        match self {
            Missing => StoreError::corrupt(path, "missing"),
            OpenError::NotRegular(kind) => StoreError::corrupt(
                path,
                format!(
                    "not a regular file (it is {kind}); a store holds only regular files, so this \
                     one is damaged or was replaced: rebuild it"
                ),
            ),
            OpenError::Io(e) => StoreError::io(path, e),
        }
    }
}

/// Opens a store file only if it is a regular file (symbolic links are followed as usual, but
/// must end at one): a FIFO would block the open or the read forever, a device such as
/// /dev/zero never ends. Checked before the open and again on the opened handle; the open does
/// not block (O_NONBLOCK) in case the file changes in between.
fn open_regular(path: &Path) -> Result<File, OpenError> {
    let kind = |t: std::fs::FileType| -> Option<&'static str> {
        #[cfg(unix)]
        {
            use std::os::unix::fs::FileTypeExt;
            if t.is_fifo() {
                return Some("a FIFO");
            }
            if t.is_char_device() || t.is_block_device() {
                return Some("a device");
            }
            if t.is_socket() {
                return Some("a socket");
            }
        }
        if t.is_dir() {
            Some("a directory")
        } else if t.is_file() {
            None
        } else {
            Some("not a file")
        }
    };
    let io = |e: std::io::Error| {
        if e.kind() == std::io::ErrorKind::NotFound {
            Missing
        } else {
            OpenError::Io(e)
        }
    };
    if let Some(k) = kind(std::fs::metadata(path).map_err(io)?.file_type()) {
        return Err(OpenError::NotRegular(k));
    }
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK);
    }
    let f = options.open(path).map_err(io)?;
    if let Some(k) = kind(f.metadata().map_err(OpenError::Io)?.file_type()) {
        return Err(OpenError::NotRegular(k));
    }
    Ok(f)
}
