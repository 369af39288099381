//! The page table: for every brick of every level, one u32 saying where its voxels are, in one
//! storage buffer a shader indexes (the virtual-memory scheme of GigaVoxels, Crassin et al. 2009,
//! and Hadwiger et al. 2012).
//!
//! # Buffer layout (u32 words; what `shader::POOL_WGSL` reads)
//! ```text
//! word 0            L: number of levels
//! word 1            N: number of entries (bricks of all levels)
//! word 2            B: brick edge (core voxels)
//! word 3            A: apron
//! words 4+4l..8+4l  level l: [first entry word, bricks x, bricks y, bricks z]
//! words H..H+N      entries, H = 4 + 4L; level l's brick (x, y, z) at
//!                   first(l) + (z·by + y)·bx + x
//! words H+N..H+2N   values: the f32 bits of a uniform brick's value, at its entry word + N
//! ```
//! An entry:
//! ```text
//! bits 31..30  state: 0 not resident, 1 resident, 2 uniform, 3 reserved
//! bit  29      empty: the frame shows nothing of this brick (skip it), whatever its state
//! bits 28..0   resident: the pool slot; otherwise 0
//! ```
//! A sample in a brick that is not resident takes the nearest ancestor that is resident or
//! uniform ([`PageTable::resolve`]; the shader walks the parents the same way, at most L − 1
//! steps). The table starts from the store's records: uniform bricks are uniform (with their
//! value), every other brick not resident. Changes are kept as dirty words and written with
//! one `write_buffer` per run of nearby words ([`PageTable::sync`]).

use brickvol_store::{BrickKey, Layout, Store};

use crate::device::Gpu;
use crate::error::{GpuError, Result};
use crate::pool::Upload;

/// The bit of a state in an entry.
const STATE_SHIFT: u32 = 30;
/// The empty flag.
pub const EMPTY_BIT: u32 = 1 << 29;
/// The slot field.
pub const SLOT_MASK: u32 = (1 << 29) - 1;
/// The most slots an entry can name.
pub const MAX_SLOTS: u32 = SLOT_MASK + 1;
/// Header words before the level table.
pub const HEADER_WORDS: usize = 4;
/// Words per level in the level table.
pub const LEVEL_WORDS: usize = 4;
/// Words between two nearby dirty words below which one write covers both.
const MERGE_GAP: usize = 16;

/// Where a brick's voxels are.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum State {
    /// Not on the GPU: sample the nearest resident ancestor.
    NotResident,
    /// In this pool slot.
    Resident(u32),
    /// Every voxel has this value (no slot).
    Uniform(f32),
}

/// One decoded entry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Entry {
    /// Where the voxels are.
    pub state: State,
    /// The frame skips this brick.
    pub empty: bool,
}

/// The brick a sample is taken from, after the walk up to the nearest usable ancestor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Resolved {
    /// Resident: sample `slot`, which holds `key` (the brick asked for, or an ancestor).
    Resident {
        /// The brick whose voxels are sampled.
        key: BrickKey,
        /// Its slot.
        slot: u32,
    },
    /// Uniform: every sample of `key` is `value`.
    Uniform {
        /// The brick.
        key: BrickKey,
        /// Its value.
        value: f32,
    },
    /// Neither the brick nor any ancestor is available.
    Missing,
}

/// Packs an entry (slot numbers above [`SLOT_MASK`] are refused by the setters).
pub fn encode(e: Entry) -> u32 {
    let (state, slot) = match e.state {
        State::NotResident => (0, 0),
        State::Resident(s) => (1, s & SLOT_MASK),
        State::Uniform(_) => (2, 0),
    };
    state << STATE_SHIFT | if e.empty { EMPTY_BIT } else { 0 } | slot
}

/// Unpacks an entry; `value` is the word at entry + N (used only for uniform entries). The
/// reserved state reads as not resident.
pub fn decode(word: u32, value: u32) -> Entry {
    let state = match word >> STATE_SHIFT {
        1 => State::Resident(word & SLOT_MASK),
        2 => State::Uniform(f32::from_bits(value)),
        _ => State::NotResident,
    };
    Entry {
        state,
        empty: word & EMPTY_BIT != 0,
    }
}

/// The page table of one store, on the host and (after [`PageTable::sync`]) on the GPU.
#[derive(Debug)]
pub struct PageTable {
    layout: Layout,
    /// First entry word of each level.
    first: Vec<usize>,
    entries: usize,
    words: Vec<u32>,
    dirty: Vec<usize>,
    is_dirty: Vec<bool>,
    buffer: Option<wgpu::Buffer>,
    bytes_uploaded: u64,
}

impl PageTable {
    /// A table for `layout` with every brick not resident.
    pub fn new(layout: &Layout) -> Result<PageTable> {
        let levels = layout.level_count();
        let head = HEADER_WORDS + LEVEL_WORDS * levels;
        let mut first = Vec::with_capacity(levels);
        let mut entries = 0usize;
        for s in layout.levels() {
            first.push(head + entries);
            entries = entries
                .checked_add(s.brick_count())
                .ok_or_else(|| overflow(layout))?;
        }
        let total = entries
            .checked_mul(2)
            .and_then(|v| v.checked_add(head))
            .filter(|&v| u32::try_from(v).is_ok())
            .ok_or_else(|| overflow(layout))?;
        let mut words = vec![0u32; total];
        words[0] = levels as u32;
        words[1] = entries as u32;
        words[2] = layout.brick() as u32;
        words[3] = layout.apron() as u32;
        for (l, s) in layout.levels().iter().enumerate() {
            let w = HEADER_WORDS + LEVEL_WORDS * l;
            words[w] = first[l] as u32;
            for a in 0..3 {
                words[w + 1 + a] = s.bricks[a] as u32;
            }
        }
        Ok(PageTable {
            layout: layout.clone(),
            first,
            entries,
            is_dirty: vec![false; total],
            words,
            dirty: Vec::new(),
            buffer: None,
            bytes_uploaded: 0,
        })
    }

    /// A table for `store`: its uniform bricks uniform, every other brick not resident.
    pub fn from_store(store: &Store) -> Result<PageTable> {
        let mut t = PageTable::new(store.layout())?;
        for r in store.records() {
            if r.is_uniform() {
                let key = BrickKey::new(r.level, r.coord);
                t.set(key, State::Uniform(r.uniform_value))?;
            }
        }
        Ok(t)
    }

    /// The layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// All words, as the buffer holds them.
    pub fn words(&self) -> &[u32] {
        &self.words
    }

    /// Number of entries (bricks of all levels).
    pub fn entry_count(&self) -> usize {
        self.entries
    }

    /// Buffer bytes.
    pub fn byte_len(&self) -> u64 {
        self.words.len() as u64 * 4
    }

    /// Bytes written to the GPU so far.
    pub fn bytes_uploaded(&self) -> u64 {
        self.bytes_uploaded
    }

    /// The entry word of `key`.
    pub fn word_of(&self, key: BrickKey) -> Option<usize> {
        let shape = self.layout.level(key.level as usize)?;
        Some(self.first[key.level as usize] + shape.dense_index(key.coord)?)
    }

    fn word(&self, key: BrickKey) -> Result<usize> {
        self.word_of(key).ok_or(GpuError::NoSuchBrick {
            key,
            levels: self.layout.level_count(),
        })
    }

    /// The entry of `key`.
    pub fn entry(&self, key: BrickKey) -> Option<Entry> {
        let w = self.word_of(key)?;
        Some(decode(self.words[w], self.words[w + self.entries]))
    }

    fn write(&mut self, w: usize, v: u32) {
        if self.words[w] != v {
            self.words[w] = v;
            if !self.is_dirty[w] {
                self.is_dirty[w] = true;
                self.dirty.push(w);
            }
        }
    }

    /// Sets where `key`'s voxels are (its empty flag stays).
    pub fn set(&mut self, key: BrickKey, state: State) -> Result<()> {
        let w = self.word(key)?;
        if let State::Resident(slot) = state
            && slot > SLOT_MASK
        {
            return Err(GpuError::NoSuchSlot {
                slot,
                slots: MAX_SLOTS,
            });
        }
        let empty = self.words[w] & EMPTY_BIT != 0;
        let value = match state {
            State::Uniform(v) => v.to_bits(),
            _ => 0,
        };
        self.write(w, encode(Entry { state, empty }));
        self.write(w + self.entries, value);
        Ok(())
    }

    /// Marks `key` as skipped (or not) by the frame, whatever its state.
    pub fn set_empty(&mut self, key: BrickKey, empty: bool) -> Result<()> {
        let w = self.word(key)?;
        let v = if empty {
            self.words[w] | EMPTY_BIT
        } else {
            self.words[w] & !EMPTY_BIT
        };
        self.write(w, v);
        Ok(())
    }

    /// Records what [`crate::BrickPool::upload`] did with `key`: the evicted brick is no longer
    /// resident, the uploaded one is. `Full` changes nothing.
    pub fn apply(&mut self, key: BrickKey, upload: Upload) -> Result<()> {
        match upload {
            Upload::Uniform(v) => self.set(key, State::Uniform(v)),
            Upload::Resident(slot) => self.set(key, State::Resident(slot)),
            Upload::Uploaded { slot, evicted } => {
                if let Some(old) = evicted {
                    self.set(old, State::NotResident)?;
                }
                self.set(key, State::Resident(slot))
            }
            Upload::Full => Ok(()),
        }
    }

    /// The brick a sample in `key` is taken from: `key` itself where it is resident or uniform,
    /// else its nearest such ancestor.
    pub fn resolve(&self, key: BrickKey) -> Resolved {
        let mut k = key;
        loop {
            match self.entry(k).map(|e| e.state) {
                Some(State::Resident(slot)) => return Resolved::Resident { key: k, slot },
                Some(State::Uniform(value)) => return Resolved::Uniform { key: k, value },
                Some(State::NotResident) => match self.layout.parent(k) {
                    Some(p) => k = p,
                    None => return Resolved::Missing,
                },
                None => return Resolved::Missing,
            }
        }
    }

    /// Words changed since the last [`PageTable::sync`].
    pub fn dirty_words(&self) -> usize {
        self.dirty.len()
    }

    /// Creates the storage buffer on the first call (writing every word), else writes the words
    /// changed since the last call, in runs. Returns the bytes written.
    pub fn sync(&mut self, gpu: &Gpu) -> Result<u64> {
        let size = self.byte_len();
        let limits = gpu.limits();
        let max = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        if size > max {
            return Err(GpuError::Unsupported {
                adapter: gpu.summary().label(),
                message: format!(
                    "the page table of {} bricks takes {size} bytes, above the adapter's largest \
                     storage buffer ({max} bytes): build the store with larger bricks",
                    self.entries
                ),
            });
        }
        let mut dirty = std::mem::take(&mut self.dirty);
        for &w in &dirty {
            self.is_dirty[w] = false;
        }
        let words = &self.words;
        let written = match &self.buffer {
            None => {
                let buffer = gpu.scoped("creating the page table", |d| {
                    let b = d.create_buffer(&wgpu::BufferDescriptor {
                        label: Some("page table"),
                        size,
                        usage: wgpu::BufferUsages::STORAGE
                            | wgpu::BufferUsages::COPY_DST
                            | wgpu::BufferUsages::COPY_SRC,
                        mapped_at_creation: false,
                    });
                    gpu.queue().write_buffer(&b, 0, bytemuck::cast_slice(words));
                    b
                })?;
                self.buffer = Some(buffer);
                Ok(size)
            }
            Some(buffer) => {
                dirty.sort_unstable();
                let mut total = 0u64;
                gpu.scoped("updating the page table", |_| {
                    let mut i = 0;
                    while i < dirty.len() {
                        let (start, mut end) = (dirty[i], dirty[i] + 1);
                        i += 1;
                        while i < dirty.len() && dirty[i] <= end + MERGE_GAP {
                            end = dirty[i] + 1;
                            i += 1;
                        }
                        let bytes = bytemuck::cast_slice(&words[start..end]);
                        gpu.queue().write_buffer(buffer, start as u64 * 4, bytes);
                        total += bytes.len() as u64;
                    }
                })
                .map(|()| total)
            }
        };
        // After a failed update the GPU copy is unknown: the next sync writes it whole.
        let written = written.inspect_err(|_| self.buffer = None)?;
        self.bytes_uploaded += written;
        Ok(written)
    }

    /// The storage buffer, once [`PageTable::sync`] made it.
    pub fn buffer(&self) -> Option<&wgpu::Buffer> {
        self.buffer.as_ref()
    }
}

fn overflow(layout: &Layout) -> GpuError {
    GpuError::Overflow {
        what: "the page table",
        detail: format!(
            "{} levels of {:?} bricks do not fit 32-bit word indices",
            layout.level_count(),
            layout.levels().first().map(|s| s.bricks)
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use brickvol_volume::Grid;

    fn layout() -> Layout {
        let grid = Grid {
            dims: [40, 36, 20],
            spacing: [1.0; 3],
            origin: [0.0; 3],
        };
        Layout::new(grid, 8, 1, None)
    }

    #[test]
    fn entries_round_trip_and_say_their_bits() {
        for state in [
            State::NotResident,
            State::Resident(0),
            State::Resident(SLOT_MASK),
            State::Uniform(-3.5),
            State::Uniform(f32::NAN),
        ] {
            for empty in [false, true] {
                let e = Entry { state, empty };
                let value = match state {
                    State::Uniform(v) => v.to_bits(),
                    _ => 0,
                };
                let d = decode(encode(e), value);
                assert_eq!(format!("{d:?}"), format!("{e:?}"));
            }
        }
        assert_eq!(
            encode(Entry {
                state: State::Resident(5),
                empty: false
            }),
            1 << 30 | 5
        );
        assert_eq!(
            encode(Entry {
                state: State::Uniform(1.0),
                empty: true
            }),
            2 << 30 | 1 << 29
        );
    }

    #[test]
    fn header_and_offsets_describe_the_levels() {
        let l = layout();
        let t = PageTable::new(&l).unwrap();
        let w = t.words();
        let n: usize = l.levels().iter().map(|s| s.brick_count()).sum();
        assert_eq!(w[0] as usize, l.level_count());
        assert_eq!(w[1] as usize, n);
        assert_eq!((w[2], w[3]), (8, 1));
        assert_eq!(
            w.len(),
            HEADER_WORDS + LEVEL_WORDS * l.level_count() + 2 * n
        );
        let mut next = HEADER_WORDS + LEVEL_WORDS * l.level_count();
        for (i, s) in l.levels().iter().enumerate() {
            let h = &w[HEADER_WORDS + LEVEL_WORDS * i..][..4];
            assert_eq!(h[0] as usize, next);
            assert_eq!(
                h[1..].iter().map(|&v| v as usize).collect::<Vec<_>>(),
                s.bricks
            );
            next += s.brick_count();
        }
        // Every key has its own word.
        let mut seen = std::collections::HashSet::new();
        for lv in 0..l.level_count() {
            for k in l.bricks(lv) {
                assert!(seen.insert(t.word_of(k).unwrap()));
            }
        }
        assert_eq!(seen.len(), n);
        let bad = BrickKey::new(0, [5, 0, 0]);
        assert!(t.word_of(bad).is_none());
    }

    #[test]
    fn resolve_walks_to_the_nearest_usable_ancestor() {
        let l = layout();
        let mut t = PageTable::new(&l).unwrap();
        let k = BrickKey::new(0, [4, 3, 2]);
        assert_eq!(t.resolve(k), Resolved::Missing);
        let top = BrickKey::new(l.level_count() as u32 - 1, [0, 0, 0]);
        t.set(top, State::Resident(7)).unwrap();
        assert_eq!(t.resolve(k), Resolved::Resident { key: top, slot: 7 });
        let p = l.parent(k).unwrap();
        t.set(p, State::Uniform(2.5)).unwrap();
        assert_eq!(t.resolve(k), Resolved::Uniform { key: p, value: 2.5 });
        t.apply(
            k,
            Upload::Uploaded {
                slot: 3,
                evicted: None,
            },
        )
        .unwrap();
        assert_eq!(t.resolve(k), Resolved::Resident { key: k, slot: 3 });
        // Evicted by another upload: not resident again, back to the parent.
        let other = BrickKey::new(0, [0, 0, 0]);
        t.apply(
            other,
            Upload::Uploaded {
                slot: 3,
                evicted: Some(k),
            },
        )
        .unwrap();
        assert_eq!(t.entry(k).unwrap().state, State::NotResident);
        assert_eq!(t.resolve(k), Resolved::Uniform { key: p, value: 2.5 });
        // The empty flag survives state changes.
        t.set_empty(k, true).unwrap();
        t.set(k, State::Resident(9)).unwrap();
        assert!(t.entry(k).unwrap().empty);
        assert!(matches!(
            t.set(k, State::Resident(MAX_SLOTS)),
            Err(GpuError::NoSuchSlot { .. })
        ));
        assert!(matches!(
            t.set(BrickKey::new(9, [0; 3]), State::NotResident),
            Err(GpuError::NoSuchBrick { .. })
        ));
    }

    #[test]
    fn dirty_words_are_counted_once() {
        let mut t = PageTable::new(&layout()).unwrap();
        let k = BrickKey::new(0, [1, 1, 1]);
        t.set(k, State::Resident(1)).unwrap();
        t.set(k, State::Resident(2)).unwrap();
        assert_eq!(t.dirty_words(), 1);
        t.set(k, State::Uniform(1.0)).unwrap();
        assert_eq!(t.dirty_words(), 2);
        // Writing the same value again marks nothing.
        t.set(k, State::Uniform(1.0)).unwrap();
        assert_eq!(t.dirty_words(), 2);
    }
}
