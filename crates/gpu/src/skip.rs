//! Empty-space skipping inside resident bricks: per pool slot, the macro-cells of its brick
//! ([`brickvol_store::MacroCells`], 8³ voxels each) as the ray caster reads them, in one storage
//! buffer (bind group 1, binding 6).
//!
//! # Layout (u32 words, [`SlotCells::words`] per slot, slot `s` from `s · words`)
//! - `ceil(n / 4)` words of skip distances, one byte per cell (cell `i` in byte `i % 4` of word
//!   `i / 4`), `n = cells³` cells x fastest: 0 where the cell can show anything under the frame's
//!   [`Relevance`], else the Chebyshev distance to the nearest cell that can
//!   ([`Relevance::skip_distances`], the CPU renderer's numbers): a ray crosses the cube of cells
//!   within distance − 1 unsampled. All 0 with skipping off.
//! - `2n` words: each cell's value range `[min, max]` as f32 bits (MIP and MinIP skip a visible
//!   cell whose range cannot change the ray's projection, as the CPU does).
//!
//! The distances depend on the frame's relevance (mode, transfer function, step, isovalue): a
//! slot's are written when its brick is uploaded and all are rewritten when the relevance
//! changes ([`SlotCells::sync`]).

use brickvol_frame::Relevance;
use brickvol_store::{MACRO_CELL, MacroCells};

use crate::device::Gpu;
use crate::error::{GpuError, Result};

/// The macro-cells of every pool slot, on the host and in a GPU buffer.
pub struct SlotCells {
    cells: u32,
    words: u32,
    ranges: Vec<Option<MacroCells>>,
    host: Vec<u32>,
    buffer: wgpu::Buffer,
    /// The relevance the distances were made for.
    key: Option<String>,
    /// Slots whose distances are not made yet.
    stale: Vec<u32>,
    /// Slots whose words changed since the last upload.
    dirty: Vec<u32>,
}

impl SlotCells {
    /// Room for `slots` slots of payload edge `edge`.
    pub fn new(gpu: &Gpu, slots: u32, edge: u32) -> Result<SlotCells> {
        let cells = (edge.saturating_sub(1) as usize)
            .div_ceil(MACRO_CELL)
            .max(1) as u32;
        let n = cells.pow(3);
        let words = n.div_ceil(4) + 2 * n;
        let len = u64::from(slots) * u64::from(words);
        let bytes = len * 4;
        let max = gpu.limits().max_storage_buffer_binding_size;
        if bytes > max {
            return Err(GpuError::Unsupported {
                adapter: gpu.summary().label(),
                message: format!(
                    "the macro-cells of {slots} pool slots take {bytes} bytes, above the \
                     adapter's largest storage buffer ({max} bytes): lower --gpu-budget"
                ),
            });
        }
        let buffer = gpu.scoped("creating the macro-cell buffer", |d| {
            d.create_buffer(&wgpu::BufferDescriptor {
                label: Some("macro-cells"),
                size: bytes.max(4),
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        })?;
        Ok(SlotCells {
            cells,
            words,
            ranges: vec![None; slots as usize],
            host: vec![0; len as usize],
            buffer,
            key: None,
            stale: Vec::new(),
            dirty: Vec::new(),
        })
    }

    /// Cells per axis of a slot.
    pub fn cells(&self) -> u32 {
        self.cells
    }

    /// Words per slot.
    pub fn words(&self) -> u32 {
        self.words
    }

    /// The buffer the shader reads.
    pub fn buffer(&self) -> &wgpu::Buffer {
        &self.buffer
    }

    /// Slot `slot` now holds a brick with these macro-cells.
    pub fn set(&mut self, slot: u32, cells: &MacroCells) {
        let n = self.cells.pow(3) as usize;
        debug_assert_eq!(cells.min.len(), n, "macro-cells of another brick edge");
        let base = slot as usize * self.words as usize + n.div_ceil(4);
        for (i, (lo, hi)) in cells.min.iter().zip(&cells.max).enumerate().take(n) {
            self.host[base + 2 * i] = lo.to_bits();
            self.host[base + 2 * i + 1] = hi.to_bits();
        }
        self.ranges[slot as usize] = Some(cells.clone());
        self.stale.push(slot);
        self.dirty.push(slot);
    }

    /// Makes every slot's distances those of the frame's relevance (named by `key`, made by
    /// `relevance` only when some slot needs it; `ess` false: no skipping) and uploads the slots
    /// that changed.
    pub fn sync<'a>(
        &mut self,
        gpu: &Gpu,
        key: &str,
        relevance: impl FnOnce() -> Relevance<'a>,
        ess: bool,
    ) {
        let key = format!("{key}|ess={ess}");
        if self.key.as_deref() != Some(key.as_str()) {
            self.stale = (0..self.ranges.len() as u32).collect();
            self.key = Some(key);
        }
        if !self.stale.is_empty() {
            let relevance = relevance();
            let n = self.cells.pow(3) as usize;
            for slot in std::mem::take(&mut self.stale) {
                let Some(cells) = &self.ranges[slot as usize] else {
                    continue;
                };
                let base = slot as usize * self.words as usize;
                let words = &mut self.host[base..base + n.div_ceil(4)];
                words.fill(0);
                if ess {
                    for (i, d) in relevance.skip_distances(cells).into_iter().enumerate() {
                        words[i / 4] |= u32::from(d) << (8 * (i % 4));
                    }
                }
                self.dirty.push(slot);
            }
        }
        let mut dirty = std::mem::take(&mut self.dirty);
        if dirty.is_empty() {
            return;
        }
        dirty.sort_unstable();
        dirty.dedup();
        let w = self.words as usize;
        // Runs of consecutive slots, one write each.
        let mut i = 0;
        while i < dirty.len() {
            let mut j = i + 1;
            while j < dirty.len() && dirty[j] == dirty[j - 1] + 1 {
                j += 1;
            }
            let (a, b) = (dirty[i] as usize * w, (dirty[j - 1] as usize + 1) * w);
            gpu.queue().write_buffer(
                &self.buffer,
                (a * 4) as u64,
                bytemuck::cast_slice(&self.host[a..b]),
            );
            i = j;
        }
    }
}
