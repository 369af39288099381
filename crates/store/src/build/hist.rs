//! Per-brick value histograms (the `histograms.bin` side table of format 1.1).
//!
//! The volume's value range is known only at the end of the streaming pass, so each level-0 brick
//! first counts its core voxels into 256 fine local bins over its own payload range (exact single
//! values where an integer brick spans fewer than 256 of them, power-of-two widths otherwise),
//! kept in a scratch file. At the end every local histogram is rebinned into the
//! [`HIST_BINS`] global bins over the volume's value range, and each coarse brick's histogram is
//! the sum of its children's (their cores partition its core). Memory holds one level's coarse
//! table at a time, never a table per level-0 brick.

use std::os::unix::fs::FileExt;

use super::*;
use crate::format::{HIST_BINS, HIST_FILE, HistHeader};

/// Fine bins of a level-0 brick before the volume's range is known.
pub(super) const LOCAL_BINS: usize = 256;

/// A level-0 brick's core voxels in [`LOCAL_BINS`] bins over its own range: bin `j` holds values
/// `lo + j·width ≤ v < lo + (j + 1)·width` (for integers: the `width` integers from
/// `lo + j·width`). NaN and ±Inf voxels are not counted.
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub(super) struct LocalHist {
    pub(super) lo: f64,
    pub(super) width: f64,
    pub(super) counts: [u32; LOCAL_BINS],
}

impl LocalHist {
    /// Counts the core box `[lo, hi)` (payload-local) of a payload of edge `pe`; `range` is the
    /// payload's [min, max] (a superset of the core's).
    pub(super) fn count<T: Scalar>(
        payload: &[T],
        pe: usize,
        (lo, hi): ([usize; 3], [usize; 3]),
        range: Option<(T, T)>,
    ) -> LocalHist {
        let mut h = LocalHist {
            lo: 0.0,
            width: 1.0,
            counts: [0; LOCAL_BINS],
        };
        let Some((min, max)) = range else {
            return h; // every voxel NaN
        };
        let rows = (lo[2]..hi[2]).flat_map(|k| (lo[1]..hi[1]).map(move |j| (j, k)));
        if T::TYPE == ScalarType::F32 {
            let (mn, mx) = (min.to_f64(), max.to_f64());
            if !(mn.is_finite() && mx.is_finite()) {
                // ±Inf in the payload: bin over the finite values of the core.
                let (mut a, mut b) = (f64::INFINITY, f64::NEG_INFINITY);
                for (j, k) in rows.clone() {
                    for &v in &payload[(k * pe + j) * pe + lo[0]..(k * pe + j) * pe + hi[0]] {
                        let f = v.to_f64();
                        if f.is_finite() {
                            a = a.min(f);
                            b = b.max(f);
                        }
                    }
                }
                if a > b {
                    return h;
                }
                h.lo = a;
                h.width = (b - a) / LOCAL_BINS as f64;
            } else {
                h.lo = mn;
                h.width = (mx - mn) / LOCAL_BINS as f64;
            }
            let scale = if h.width > 0.0 { 1.0 / h.width } else { 0.0 };
            for (j, k) in rows {
                for &v in &payload[(k * pe + j) * pe + lo[0]..(k * pe + j) * pe + hi[0]] {
                    let f = v.to_f64();
                    if f.is_finite() {
                        let b = (((f - h.lo) * scale) as usize).min(LOCAL_BINS - 1);
                        h.counts[b] += 1;
                    }
                }
            }
            return h;
        }
        // Integers: bin = (v − min) >> shift, the smallest shift that fits 256 bins.
        let (mn, mx) = (min.to_f64() as i64, max.to_f64() as i64);
        let span = (mx - mn) as u64;
        let shift = (0..32)
            .find(|&s| span >> s < LOCAL_BINS as u64)
            .unwrap_or(32);
        h.lo = mn as f64;
        h.width = (1u64 << shift) as f64;
        for (j, k) in rows {
            for &v in &payload[(k * pe + j) * pe + lo[0]..(k * pe + j) * pe + hi[0]] {
                let b = ((v.to_f64() as i64 - mn) as u64 >> shift) as usize;
                h.counts[b] += 1;
            }
        }
        h
    }

    /// A uniform brick of `n` core voxels of value `v`.
    pub(super) fn uniform(v: f64, n: u32) -> LocalHist {
        let mut h = LocalHist {
            lo: v,
            width: 1.0,
            counts: [0; LOCAL_BINS],
        };
        if v.is_finite() {
            h.counts[0] = n;
        }
        h
    }

    /// Adds these counts into `out`, [`HIST_BINS`] global bins over `[gmin, gmax]`: each value
    /// goes to bin `floor((v − gmin) / (gmax − gmin) · bins)`, the last bin closed. A local bin
    /// spanning several global bins is split in proportion to the integers (for integer types) or
    /// the length (f32) of its interval in each.
    pub(super) fn rebin_into(&self, integer: bool, gmin: f64, gmax: f64, out: &mut [f32]) {
        let n = out.len();
        let w = (gmax - gmin) / n as f64;
        let bin = |v: f64| -> usize {
            if w > 0.0 {
                (((v - gmin) / w).floor().max(0.0) as usize).min(n - 1)
            } else {
                0
            }
        };
        for (j, &c) in self.counts.iter().enumerate() {
            if c == 0 {
                continue;
            }
            let a = self.lo + j as f64 * self.width;
            if integer {
                // The integers a ..= b, clipped to the volume's range.
                let b = (a + self.width - 1.0).min(gmax);
                let (ga, gb) = (bin(a), bin(b));
                if ga == gb {
                    out[ga] += c as f32;
                    continue;
                }
                let total = b - a + 1.0;
                let mut from = a;
                for (g, o) in out.iter_mut().enumerate().take(gb + 1).skip(ga) {
                    // The first integer of the next global bin.
                    let next = if g == gb {
                        b + 1.0
                    } else {
                        (gmin + (g + 1) as f64 * w).ceil().max(from)
                    };
                    *o += (c as f64 * (next - from) / total) as f32;
                    from = next;
                }
            } else {
                let b = a + self.width;
                let (ga, gb) = (bin(a), bin(b.min(gmax)));
                if ga == gb || self.width <= 0.0 {
                    out[ga] += c as f32;
                    continue;
                }
                for (g, o) in out.iter_mut().enumerate().take(gb + 1).skip(ga) {
                    let lo = a.max(gmin + g as f64 * w);
                    let hi = if g == gb {
                        b
                    } else {
                        b.min(gmin + (g + 1) as f64 * w)
                    };
                    *o += (c as f64 * ((hi - lo) / self.width).max(0.0)) as f32;
                }
            }
        }
    }
}

/// The level-0 local histograms of a build, one fixed-size record per brick (dense order) in a
/// scratch file of the partial directory.
pub(super) struct LocalHists {
    file: File,
    path: PathBuf,
}

const LOCAL_BYTES: u64 = std::mem::size_of::<LocalHist>() as u64;

impl LocalHists {
    pub(super) fn create(dir: &Path) -> Result<LocalHists> {
        let path = dir.join("hist0.tmp");
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&path)
            .map_err(|e| StoreError::io(&path, e))?;
        Ok(LocalHists { file, path })
    }

    pub(super) fn put(&self, dense: usize, h: &LocalHist) -> Result<()> {
        self.file
            .write_all_at(bytemuck::bytes_of(h), dense as u64 * LOCAL_BYTES)
            .map_err(|e| StoreError::io(&self.path, e))
    }

    /// Writes `histograms.bin` for the records of `index` (index order), removes the scratch file,
    /// and returns the table's bytes.
    pub(super) fn finish(
        self,
        dir: &Path,
        layout: &Layout,
        index: &[u8],
        integer: bool,
        range: Option<[f64; 2]>,
    ) -> Result<u64> {
        let [gmin, gmax] = range.unwrap_or([0.0, 0.0]);
        let records: &[BrickRecord] = bytemuck::cast_slice(&index[format::INDEX_HEADER_BYTES..]);
        // Index position of every brick, per level (dense order → record).
        let mut position: Vec<Vec<u64>> = layout
            .levels()
            .iter()
            .map(|s| vec![u64::MAX; s.brick_count()])
            .collect();
        for (i, r) in records.iter().enumerate() {
            let shape = layout.level(r.level as usize).expect("validated level");
            position[r.level as usize][shape.dense_index(r.coord).expect("in the grid")] = i as u64;
        }
        let path = dir.join(HIST_FILE);
        let out = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&path)
            .map_err(|e| StoreError::io(&path, e))?;
        let row = HIST_BINS * 4;
        let body_start = std::mem::size_of::<HistHeader>() as u64;
        let write_row = |i: u64, h: &[f32]| -> Result<()> {
            out.write_all_at(bytemuck::cast_slice(h), body_start + i * row as u64)
                .map_err(|e| StoreError::io(&path, e))
        };
        // Level 0 streams from the scratch file, each row summed into its level-1 parent; each
        // coarser level is then one table, summed into the next.
        let mut coarse: Vec<[f32; HIST_BINS]> = Vec::new();
        for (l, shape) in layout.levels().iter().enumerate() {
            let parents = layout.level(l + 1);
            let mut next = vec![[0f32; HIST_BINS]; parents.map_or(0, |s| s.brick_count())];
            let mut add_to_parent = |d: usize, h: &[f32; HIST_BINS]| {
                if let Some(ps) = parents {
                    let parent = BrickKey::new(l as u32, shape.coord_of(d)).parent();
                    let p = ps.dense_index(parent.coord).expect("parent exists");
                    for (o, v) in next[p].iter_mut().zip(h) {
                        *o += v;
                    }
                }
            };
            if l == 0 {
                let mut local = LocalHist::zeroed();
                for (d, &at) in position[0].iter().enumerate() {
                    self.file
                        .read_exact_at(bytemuck::bytes_of_mut(&mut local), d as u64 * LOCAL_BYTES)
                        .map_err(|e| StoreError::io(&self.path, e))?;
                    let mut h = [0f32; HIST_BINS];
                    local.rebin_into(integer, gmin, gmax, &mut h);
                    write_row(at, &h)?;
                    add_to_parent(d, &h);
                }
            } else {
                for (d, h) in coarse.iter().enumerate() {
                    write_row(position[l][d], h)?;
                    add_to_parent(d, h);
                }
            }
            coarse = next;
        }
        // The header binds the table to this index and seals the body (hashed in chunks).
        let body_len = records.len() as u64 * row as u64;
        let mut hasher = xxhash_rust::xxh3::Xxh3::new();
        let mut buf = vec![0u8; 4 << 20];
        let mut at = 0u64;
        while at < body_len {
            let n = (body_len - at).min(buf.len() as u64) as usize;
            out.read_exact_at(&mut buf[..n], body_start + at)
                .map_err(|e| StoreError::io(&path, e))?;
            hasher.update(&buf[..n]);
            at += n as u64;
        }
        let header = HistHeader::new(
            records.len() as u64,
            xxhash_rust::xxh3::xxh3_64(index),
            hasher.digest(),
            [gmin, gmax],
        );
        out.write_all_at(bytemuck::bytes_of(&header), 0)
            .map_err(|e| StoreError::io(&path, e))?;
        out.sync_all().map_err(|e| StoreError::io(&path, e))?;
        drop(self.file);
        std::fs::remove_file(&self.path).map_err(|e| StoreError::io(&self.path, e))?;
        Ok(body_start + body_len)
    }
}
