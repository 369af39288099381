//! `Store`: a built store opened read-only, validated, with bricks decoded through the cache.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use brickvol_volume::{Region, Scalar, ScalarType, with_scalar};
use memmap2::Mmap;

use crate::brick::{Brick, BrickData, BrickPlace, uniform_voxel};
use crate::buf::AlignedBuf;
use crate::cache::BrickCache;
use crate::error::{Result, StoreError};
use crate::format::{
    self, BrickRecord, DATA_FILE, HIST_FILE, HistHeader, INDEX_FILE, INDEX_HEADER_BYTES, LevelInfo,
    MANIFEST_FILE, Manifest, codec, flags,
};
use crate::layout::{BrickKey, Layout, LevelShape};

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

/// A store opened read-only. Shareable across threads (`Arc<Store>`).
pub struct Store {
    path: PathBuf,
    manifest: Manifest,
    layout: Layout,
    index: Mmap,
    data: Mmap,
    /// Per level, the record index of every brick in dense order (x fastest).
    tables: Vec<Vec<u32>>,
    /// `histograms.bin` (format ≥ 1.1) and its validated header.
    hists: Option<(Mmap, HistHeader)>,
    cache: BrickCache,
}

/// The per-brick value histograms of a store (format 1.1, `histograms.bin`): for every brick, the
/// level-0 voxels under its core counted in equal bins over the volume's finite value range (see
/// [`HistHeader`]). Read in place from the map. Transfer-function-space level of detail (Ljung,
/// Lundström, Ynnerman 2004) estimates a coarse brick's classified error from them.
#[derive(Clone, Copy, Debug)]
pub struct BrickHistograms<'s> {
    header: HistHeader,
    rows: &'s [f32],
}

impl<'s> BrickHistograms<'s> {
    /// Bins per brick.
    pub fn bins(&self) -> usize {
        self.header.bins as usize
    }

    /// `[lo, hi]`: the lower edge of bin 0 and the upper edge of the last bin.
    pub fn range(&self) -> [f64; 2] {
        [self.header.lo, self.header.hi]
    }

    /// The bin a finite value falls in (values outside the range go to the first or last bin);
    /// `None` for NaN and ±Inf.
    pub fn bin_of(&self, v: f64) -> Option<usize> {
        if !v.is_finite() {
            return None;
        }
        let [lo, hi] = self.range();
        let n = self.bins();
        Some(if hi > lo {
            (((v - lo) / (hi - lo) * n as f64).floor().max(0.0) as usize).min(n - 1)
        } else {
            0
        })
    }

    /// The value interval `[lower, upper)` of bin `j` (the last bin is closed).
    pub fn bin_edges(&self, j: usize) -> (f64, f64) {
        let [lo, hi] = self.range();
        let w = (hi - lo) / self.bins() as f64;
        (lo + j as f64 * w, lo + (j + 1) as f64 * w)
    }

    /// The row of record `i` of the index (see [`Store::records`]).
    pub fn row(&self, i: usize) -> Option<&'s [f32]> {
        let n = self.bins();
        self.rows.get(i * n..(i + 1) * n)
    }
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

const MAX_MANIFEST_BYTES: u64 = 64 << 20;

/// The records of one level as a dense table in brick-grid order (x fastest): what a GPU page
/// table is built from. Read in place from the index map.
#[derive(Clone, Copy, Debug)]
pub struct LevelTable<'s> {
    level: u32,
    shape: LevelShape,
    table: &'s [u32],
    records: &'s [BrickRecord],
}

impl<'s> LevelTable<'s> {
    /// The level.
    pub fn level(&self) -> u32 {
        self.level
    }

    /// Voxel and brick counts of the level.
    pub fn shape(&self) -> &LevelShape {
        &self.shape
    }

    /// The record of the brick at `coord`, if it exists.
    pub fn get(&self, coord: [u32; 3]) -> Option<&'s BrickRecord> {
        let i = self.shape.dense_index(coord)?;
        Some(&self.records[self.table[i] as usize])
    }

    /// Every record of the level in dense order (x fastest, then y, then z).
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &'s BrickRecord> + 's {
        let records = self.records;
        self.table.iter().map(move |&i| &records[i as usize])
    }
}

impl Store {
    /// Opens a store with the default options.
    pub fn open(path: &Path) -> Result<Store> {
        Store::open_with(path, &StoreOptions::default())
    }

    /// Opens and validates a store: manifest (format, version, self-checksum, level shapes, codec),
    /// index (size, checksums, header, every record's position, flags and payload bounds) and data
    /// size. Payload checksums are checked when a brick is first decoded.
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
        let (manifest, layout) = Manifest::parse(&text).map_err(corrupt)?;

        let index = map_file(&path.join(INDEX_FILE))?;
        let data = map_file(&path.join(DATA_FILE))?;
        format::check_data_header(&data, &manifest).map_err(corrupt)?;
        let tables =
            format::check_index(&index, &manifest, &layout, data.len() as u64).map_err(corrupt)?;
        let hists = if manifest.format_minor >= 1 {
            let map = map_file(&path.join(HIST_FILE))?;
            let header = format::check_histograms(&map, &manifest).map_err(corrupt)?;
            Some((map, header))
        } else {
            None
        };
        let brick_bytes = manifest.payload_bytes() as u64;
        Ok(Store {
            path: path.to_path_buf(),
            manifest,
            layout,
            index,
            data,
            tables,
            hists,
            cache: BrickCache::new(options.cache_bytes, brick_bytes),
        })
    }

    /// The store's directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The validated manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Where the voxel axes point in the patient, when the input or the build said; `None` for
    /// stores without one (renderers then take the axes as DICOM's LPS, see
    /// [`brickvol_volume::Orientation::LPS`]).
    pub fn orientation(&self) -> Option<brickvol_volume::Orientation> {
        self.manifest.orientation
    }

    /// Level, brick and world geometry.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The stored voxel type.
    pub fn scalar(&self) -> ScalarType {
        self.manifest.scalar
    }

    /// Number of levels (at least 1).
    pub fn level_count(&self) -> usize {
        self.layout.level_count()
    }

    /// Level `l` as the manifest records it.
    pub fn level(&self, l: usize) -> Result<&LevelInfo> {
        self.manifest.levels.get(l).ok_or(StoreError::NoSuchLevel {
            level: l,
            levels: self.level_count(),
        })
    }

    /// Level `l`'s records as a dense table.
    pub fn level_table(&self, l: usize) -> Result<LevelTable<'_>> {
        let shape = *self.layout.level(l).ok_or(StoreError::NoSuchLevel {
            level: l,
            levels: self.level_count(),
        })?;
        Ok(LevelTable {
            level: l as u32,
            shape,
            table: &self.tables[l],
            records: self.records(),
        })
    }

    /// All records, in file order (coarsest level first, Morton order inside a level).
    pub fn records(&self) -> &[BrickRecord] {
        bytemuck::cast_slice(&self.index[INDEX_HEADER_BYTES..])
    }

    /// The record of a brick, if it exists.
    pub fn record(&self, key: BrickKey) -> Option<&BrickRecord> {
        let shape = self.layout.level(key.level as usize)?;
        let i = shape.dense_index(key.coord)?;
        self.records()
            .get(self.tables[key.level as usize][i] as usize)
    }

    /// The per-brick histograms; `None` for a format-1.0 store, which has none.
    pub fn brick_histograms(&self) -> Option<BrickHistograms<'_>> {
        let (map, header) = self.hists.as_ref()?;
        Some(BrickHistograms {
            header: *header,
            rows: bytemuck::cast_slice(&map[64..]),
        })
    }

    /// The value histogram of a brick's core footprint (see [`BrickHistograms`]).
    pub fn histogram(&self, key: BrickKey) -> Option<&[f32]> {
        let shape = self.layout.level(key.level as usize)?;
        let i = self.tables[key.level as usize][shape.dense_index(key.coord)?];
        self.brick_histograms()?.row(i as usize)
    }

    /// The whole volume's value histogram, in the bins of [`BrickHistograms`], from the index
    /// alone: every level-0 voxel is counted once in each level (coarse bricks sum their
    /// children), so the coarsest level's bricks sum to it. None for a store without histograms
    /// (format 1.0).
    pub fn volume_histogram(&self) -> Option<Vec<f64>> {
        let h = self.brick_histograms()?;
        let top = self.level_count() - 1;
        let mut bins = vec![0f64; h.bins()];
        for rec in self.level_table(top).ok()?.iter() {
            let row = self.histogram(BrickKey::new(top as u32, rec.coord))?;
            for (b, &c) in bins.iter_mut().zip(row) {
                *b += f64::from(c);
            }
        }
        Some(bins)
    }

    fn record_or_err(&self, key: BrickKey) -> Result<&BrickRecord> {
        self.record(key).ok_or(StoreError::NoSuchBrick(key))
    }

    /// The brick cache.
    pub fn cache(&self) -> &BrickCache {
        &self.cache
    }

    /// The stored (encoded) payload bytes of a brick; empty for a uniform brick. Bounds were
    /// checked at open.
    pub fn stored_payload(&self, key: BrickKey) -> Result<&[u8]> {
        let rec = self.record_or_err(key)?;
        Ok(&self.data[rec.offset as usize..rec.offset as usize + rec.length as usize])
    }

    fn place(&self, key: BrickKey) -> Result<BrickPlace> {
        BrickPlace::new(&self.layout, key).ok_or(StoreError::NoSuchBrick(key))
    }

    fn bad_brick(&self, key: BrickKey, message: String) -> StoreError {
        StoreError::BadBrick {
            path: self.path.clone(),
            key,
            message,
        }
    }

    /// Decodes a brick's payload into a caller-owned buffer of exactly
    /// [`Manifest::payload_bytes`] bytes (native order, x fastest; a uniform brick fills it with its
    /// value), verifying the checksum. `scratch` is reused across calls, so a loop over bricks
    /// allocates nothing once it has grown (GPU staging and full scans).
    pub fn decode_into(&self, key: BrickKey, dst: &mut [u8], scratch: &mut Vec<u8>) -> Result<()> {
        let rec = *self.record_or_err(key)?;
        if dst.len() != self.manifest.payload_bytes() {
            return Err(StoreError::Invalid(format!(
                "decode_into: the buffer has {} bytes, a payload {}",
                dst.len(),
                self.manifest.payload_bytes()
            )));
        }
        if rec.is_uniform() {
            with_scalar!(self.scalar(), T => {
                let v = uniform_voxel::<T>(rec.uniform_value);
                for o in dst.chunks_exact_mut(std::mem::size_of::<T>()) {
                    o.copy_from_slice(bytemuck::bytes_of(&v));
                }
            });
            return Ok(());
        }
        let stored = self.stored_payload(key)?;
        if xxhash_rust::xxh3::xxh3_64(stored) != rec.checksum {
            return Err(self.bad_brick(key, "payload fails its checksum".into()));
        }
        codec::decode(
            stored,
            self.scalar().size(),
            rec.flags & flags::SHUFFLED != 0,
            rec.flags & flags::STORED == 0,
            scratch,
            dst,
        )
        .map_err(|m| self.bad_brick(key, m))
    }

    /// Decodes a brick without the cache, verifying its checksum.
    pub fn decode(&self, key: BrickKey) -> Result<Brick> {
        let rec = *self.record_or_err(key)?;
        let place = self.place(key)?;
        if rec.is_uniform() {
            return Ok(Brick::new(
                place,
                self.scalar(),
                BrickData::Uniform(rec.uniform_value),
            ));
        }
        let mut buf = AlignedBuf::zeroed(self.manifest.payload_bytes());
        self.decode_into(key, buf.bytes_mut(), &mut Vec::new())?;
        Ok(Brick::new(place, self.scalar(), BrickData::Voxels(buf)))
    }

    /// A brick through the cache: resident, or decoded (once, however many threads ask at the
    /// same time) and inserted.
    pub fn brick(&self, key: BrickKey) -> Result<Arc<Brick>> {
        self.cache.get_or_load(key, || self.decode(key))
    }

    /// The brick if it is resident; never decodes or blocks on a decode (counts a hit or miss).
    pub fn try_brick(&self, key: BrickKey) -> Option<Arc<Brick>> {
        self.cache.get(&key)
    }

    /// The brick if resident, else its nearest resident ancestor (what a renderer draws while the
    /// finer brick loads); `None` when neither it nor any ancestor is resident. Does not count
    /// hits or misses.
    pub fn resident_or_ancestor(&self, key: BrickKey) -> Option<Arc<Brick>> {
        let mut k = Some(key).filter(|k| self.layout.contains(*k))?;
        loop {
            if let Some(b) = self.cache.peek(&k) {
                return Some(b);
            }
            k = self.layout.parent(k)?;
        }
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
        let shape = *self.layout.level(level).ok_or(StoreError::NoSuchLevel {
            level,
            levels: self.level_count(),
        })?;
        region.validate_within(shape.dims)?;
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
        let edge = self.layout.payload_edge();
        let first = self
            .layout
            .brick_of(level, region.lo)
            .expect("validated region");
        let last = self
            .layout
            .brick_of(level, region.hi.map(|v| v - 1))
            .expect("validated region");
        let mut scratch = Vec::new();
        let mut buf = AlignedBuf::default();
        for bz in first.coord[2]..=last.coord[2] {
            for by in first.coord[1]..=last.coord[1] {
                for bx in first.coord[0]..=last.coord[0] {
                    let key = BrickKey::new(level as u32, [bx, by, bz]);
                    let cached;
                    let bytes: &[u8] = if use_cache {
                        cached = self.brick(key)?;
                        match cached.payload_bytes() {
                            Some(b) => b,
                            None => &[],
                        }
                    } else {
                        let rec = self.record_or_err(key)?;
                        if rec.is_uniform() {
                            &[]
                        } else {
                            buf.resize(self.manifest.payload_bytes());
                            self.decode_into(key, buf.bytes_mut(), &mut scratch)?;
                            buf.bytes()
                        }
                    };
                    let uniform = self.record_or_err(key)?.uniform_value;
                    let core = self.layout.core(key);
                    let origin = self.layout.payload_origin(key);
                    let lo: [usize; 3] = std::array::from_fn(|i| region.lo[i].max(core.lo[i]));
                    let hi: [usize; 3] = std::array::from_fn(|i| region.hi[i].min(core.hi[i]));
                    let run = (hi[0] - lo[0]) * size;
                    for z in lo[2]..hi[2] {
                        for y in lo[1]..hi[1] {
                            let d = (((z - region.lo[2]) * rd[1] + (y - region.lo[1])) * rd[0]
                                + (lo[0] - region.lo[0]))
                                * size;
                            let out = &mut dst[d..d + run];
                            if bytes.is_empty() {
                                with_scalar!(self.scalar(), T => {
                                    let t = uniform_voxel::<T>(uniform);
                                    for o in out.chunks_exact_mut(size) {
                                        o.copy_from_slice(bytemuck::bytes_of(&t));
                                    }
                                });
                            } else {
                                // Payload-local position of level voxel (lo.x, y, z).
                                let p = [lo[0], y, z].map(|v| v as i64);
                                let [pi, pj, pk] =
                                    std::array::from_fn(|i| (p[i] - origin[i]) as usize);
                                let s = ((pk * edge + pj) * edge + pi) * size;
                                out.copy_from_slice(&bytes[s..s + run]);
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
            return Err(StoreError::WrongType {
                store: self.scalar(),
                requested: T::TYPE,
            });
        }
        region.validate_within(self.level(level)?.dims)?;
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
        region.validate_within(self.level(level)?.dims)?;
        let b = self.layout.brick();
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
