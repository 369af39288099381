//! The brick pool: a few large 3D textures ("atlases") cut into slots of `B + 2A` texels per
//! edge, each holding one decoded brick **with its apron**, so that hardware trilinear filtering
//! at any point of a slot's core reads only that brick's voxels, the same eight the CPU kernel
//! ([`brickvol_store::BrickView::sample`]) reads.
//!
//! # Texel formats and their error
//! [`TexelFormat::choose`] picks, from the store's scalar type and the adapter:
//!
//! | store | format | condition | texel → data | texel error |
//! |---|---|---|---|---|
//! | u8  | R8Unorm  | always | `255·t` | exact |
//! | u16 | R16Unorm | TEXTURE_FORMAT_16BIT_NORM | `65535·t` | exact |
//! | i16 | R16Unorm, biased | TEXTURE_FORMAT_16BIT_NORM | `65535·t − 32768` | exact |
//! | u16, i16 | R32Float | no 16-bit norm, FLOAT32_FILTERABLE | `t` | exact |
//! | f32 | R32Float | FLOAT32_FILTERABLE | `t` | exact (NaN and ±Inf kept) |
//! | u16, i16, f32 | R16Float, centred | otherwise | `t·s + o` | `≤ s·2⁻¹²` |
//!
//! ("Exact": up to the f32 rounding of `t·scale + offset`.) [`TexelFormat::choose_precise`]
//! stores u8 as R16Unorm (`257·v`, exact) instead, where 16-bit norm exists, at twice the
//! memory: see the filtering below.
//!
//! i16 is stored as unsigned with a bias (the sign bit flipped) rather than as R16Snorm: snorm
//! maps both −32768 and −32767 to −1.0, so −32768 would come back as −32767; the biased unorm
//! holds all 65536 values. R16Float maps the store's value range `[lo, hi]` onto `[−1, 1]`
//! (`o = (lo + hi)/2`, `s = (hi − lo)/2`): half's spacing below 1 is at most `2⁻¹¹`, so a texel
//! is within `2⁻¹²·s = (hi − lo)·2⁻¹³` of its voxel; NaN stays NaN and ±Inf stay ±Inf.
//!
//! Filtering adds the hardware's error ([`TexelFormat::sample_error`]). Measured by the proof
//! test (`tests/gpu.rs`) on Mesa 22.3.6's llvmpipe, GL and lavapipe alike:
//! - for the 16- and 32-bit formats the weights are float: a filtered sample is within
//!   `2⁻¹⁴·⁸` of the eight corners' range (max − min) of the CPU kernel's value, what the
//!   rounding of the normalized texture coordinate leaves (so even a sample at a voxel centre
//!   blends in its neighbours by about `2⁻¹⁵`);
//! - an **R8Unorm sample comes back quantized to 8 bits** (truncated: up to 1.2 data units off,
//!   where the CPU kernel blends in f32), which `choose_precise` avoids.
//!
//! Real GPUs blend with 8 fractional weight bits (D3D's minimum), within `2⁻⁹` of the range per
//! axis; the bound allows `3·2⁻⁸` of the range, for any adapter.
//!
//! # Slots
//! A slot is free, or holds one brick. Replacement is CLOCK: a hit sets the slot's reference bit,
//! the hand clears bits until it finds a slot whose bit is clear. A frame pins the slots it uses
//! ([`BrickPool::begin_frame`], [`BrickPool::pin`]; an upload pins its slot too): pinned slots are
//! never evicted, and an upload that finds every slot pinned returns [`Upload::Full`].
//!
//! The pool's texture bytes ([`BrickPool::pool_bytes`]) never exceed the budget it was made
//! with: the atlases are laid out in whole slots, and slots that would not fit are left out.

use std::collections::HashMap;

use brickvol_store::{Brick, BrickKey, Layout};
use brickvol_volume::ScalarType;
use bytemuck::Zeroable as _;

use crate::device::Gpu;
use crate::error::{GpuError, Result};

/// The most atlases a pool makes (the WGSL of [`crate::shader`] binds this many textures).
pub const MAX_ATLASES: usize = 4;

/// How a pool's texels encode the store's values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// u8 voxels as R8Unorm.
    U8Unorm,
    /// u8 voxels as R16Unorm, `257·v` (`v/255` exactly, filtered in more than 8 bits).
    U8AsU16Unorm,
    /// u16 voxels as R16Unorm.
    U16Unorm,
    /// i16 voxels as R16Unorm with the sign bit flipped (`v + 32768`).
    I16BiasedUnorm,
    /// Any voxel as its f32 value (exact for every store type).
    F32,
    /// Any voxel as a half float of `(v − offset)/scale`.
    F16,
}

/// The texel format of a pool, the store type it holds, and how texels map back to data values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TexelFormat {
    /// The store's voxel type.
    pub scalar: ScalarType,
    /// The atlases' format.
    pub format: wgpu::TextureFormat,
    /// How voxels become texels.
    pub encoding: Encoding,
    /// `data = texel·scale + offset`, where `texel` is what `textureSample` returns.
    pub scale: f32,
    /// See `scale`.
    pub offset: f32,
}

impl TexelFormat {
    /// The most compact exact format for `scalar` voxels on `gpu` (see the module's table), with
    /// `value_range` (the store's, `[lo, hi]`) centring R16Float. `Err` only when no filterable
    /// single-channel format exists, which no WebGPU adapter lacks.
    pub fn choose(gpu: &Gpu, scalar: ScalarType, value_range: Option<[f64; 2]>) -> Result<Self> {
        Self::pick(gpu, scalar, value_range, false)
    }

    /// [`TexelFormat::choose`], except that u8 voxels take R16Unorm where the adapter has it, so
    /// that filtered samples are not rounded to 8 bits (at twice the texture memory).
    pub fn choose_precise(
        gpu: &Gpu,
        scalar: ScalarType,
        value_range: Option<[f64; 2]>,
    ) -> Result<Self> {
        Self::pick(gpu, scalar, value_range, true)
    }

    fn pick(
        gpu: &Gpu,
        scalar: ScalarType,
        value_range: Option<[f64; 2]>,
        precise: bool,
    ) -> Result<Self> {
        let usable = |f: wgpu::TextureFormat| {
            let ff = gpu.adapter().get_texture_format_features(f);
            gpu.features().contains(f.required_features())
                && ff
                    .flags
                    .contains(wgpu::TextureFormatFeatureFlags::FILTERABLE)
                && ff
                    .allowed_usages
                    .contains(wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST)
        };
        let of = |format, encoding, scale, offset| TexelFormat {
            scalar,
            format,
            encoding,
            scale,
            offset,
        };
        use wgpu::TextureFormat as F;
        let norm16 = usable(F::R16Unorm);
        let chosen = match scalar {
            ScalarType::U8 if precise && norm16 => {
                Some(of(F::R16Unorm, Encoding::U8AsU16Unorm, 255.0, 0.0))
            }
            ScalarType::U8 => Some(of(F::R8Unorm, Encoding::U8Unorm, 255.0, 0.0)),
            ScalarType::U16 if norm16 => Some(of(F::R16Unorm, Encoding::U16Unorm, 65535.0, 0.0)),
            ScalarType::I16 if norm16 => {
                Some(of(F::R16Unorm, Encoding::I16BiasedUnorm, 65535.0, -32768.0))
            }
            _ => usable(F::R32Float).then(|| of(F::R32Float, Encoding::F32, 1.0, 0.0)),
        };
        if let Some(c) = chosen {
            return Ok(c);
        }
        if !usable(F::R16Float) {
            return Err(GpuError::Unsupported {
                adapter: gpu.summary().label(),
                message: "no filterable R16Float, R32Float or R16Unorm texture format".into(),
            });
        }
        let (offset, scale) = centre(scalar, value_range);
        Ok(of(F::R16Float, Encoding::F16, scale, offset))
    }

    /// Bytes per texel.
    pub fn texel_bytes(&self) -> usize {
        match self.format {
            wgpu::TextureFormat::R8Unorm => 1,
            wgpu::TextureFormat::R32Float => 4,
            _ => 2,
        }
    }

    /// The format's name for messages and reports ("R16Unorm").
    pub fn name(&self) -> &'static str {
        match self.encoding {
            Encoding::U8Unorm => "R8Unorm",
            Encoding::U8AsU16Unorm => "R16Unorm (u8·257)",
            Encoding::U16Unorm => "R16Unorm",
            Encoding::I16BiasedUnorm => "R16Unorm (biased i16)",
            Encoding::F32 => "R32Float",
            Encoding::F16 => "R16Float (centred)",
        }
    }

    /// The largest difference between a voxel and its texel's data value (see the module's
    /// table), not counting the f32 rounding of `texel·scale + offset`: 0 but for R16Float.
    pub fn texel_error(&self) -> f32 {
        match self.encoding {
            Encoding::F16 => self.scale * 2f32.powi(-12),
            _ => 0.0,
        }
    }

    /// A bound on |filtered sample − the CPU kernel's sample| where the eight corners span
    /// `corner_range` (max − min) and the value is about `value`: the texel error, an 8-bit
    /// result's quantization (one step, R8Unorm), `3·2⁻⁸·corner_range` for the hardware's
    /// weights (8 fractional bits per axis), and the f32 rounding of the mapping.
    pub fn sample_error(&self, value: f32, corner_range: f32) -> f32 {
        let quantized = match self.encoding {
            Encoding::U8Unorm => 1.0,
            _ => 0.0,
        };
        self.texel_error()
            + quantized
            + 3.0 * corner_range / 256.0
            + 4.0 * f32::EPSILON * (value.abs() + self.scale.abs() + self.offset.abs())
    }

    /// A texel's data value.
    pub fn decode(&self, texel: f32) -> f32 {
        texel * self.scale + self.offset
    }

    /// Puts the texels of `payload` (the store's native little-endian bytes, x fastest) in `out`.
    fn encode(&self, payload: &[u8], out: &mut Vec<u8>) {
        out.clear();
        match (self.encoding, self.scalar) {
            (Encoding::U8Unorm | Encoding::U16Unorm, _) => out.extend_from_slice(payload),
            (Encoding::U8AsU16Unorm, _) => {
                for &b in payload {
                    out.extend_from_slice(&(u16::from(b) * 257).to_le_bytes());
                }
            }
            (Encoding::I16BiasedUnorm, _) => {
                // i16 → u16 + 32768: flip the sign bit, in the high byte.
                out.extend_from_slice(payload);
                for pair in out.chunks_exact_mut(2) {
                    pair[1] ^= 0x80;
                }
            }
            (Encoding::F32, ScalarType::F32) => out.extend_from_slice(payload),
            (Encoding::F32, s) => {
                for_each_value(s, payload, |v| out.extend_from_slice(&v.to_le_bytes()));
            }
            (Encoding::F16, s) => {
                let (o, k) = (f64::from(self.offset), 1.0 / f64::from(self.scale));
                for_each_value(s, payload, |v| {
                    let t = ((f64::from(v) - o) * k) as f32;
                    out.extend_from_slice(&half::f16::from_f32(t).to_le_bytes());
                });
            }
        }
    }
}

/// `(offset, scale)` mapping `range` onto `[−1, 1]`; `(0, 1)` where there is no finite range.
fn centre(scalar: ScalarType, range: Option<[f64; 2]>) -> (f32, f32) {
    let range = range.or(match scalar {
        ScalarType::U16 => Some([0.0, 65535.0]),
        ScalarType::I16 => Some([-32768.0, 32767.0]),
        _ => None,
    });
    match range {
        Some([lo, hi]) if lo.is_finite() && hi.is_finite() && hi > lo => {
            let (o, s) = ((lo + hi) * 0.5, (hi - lo) * 0.5);
            if (s as f32).is_finite() && s as f32 > 0.0 {
                (o as f32, s as f32)
            } else {
                (0.0, 1.0)
            }
        }
        Some([lo, _]) if lo.is_finite() && (lo as f32).is_finite() => (lo as f32, 1.0),
        _ => (0.0, 1.0),
    }
}

/// Calls `f` with each voxel of `payload` as f32 (little-endian native bytes).
fn for_each_value(scalar: ScalarType, payload: &[u8], mut f: impl FnMut(f32)) {
    match scalar {
        ScalarType::U8 => payload.iter().for_each(|&b| f(f32::from(b))),
        ScalarType::U16 => payload
            .chunks_exact(2)
            .for_each(|c| f(f32::from(u16::from_le_bytes([c[0], c[1]])))),
        ScalarType::I16 => payload
            .chunks_exact(2)
            .for_each(|c| f(f32::from(i16::from_le_bytes([c[0], c[1]])))),
        ScalarType::F32 => payload
            .chunks_exact(4)
            .for_each(|c| f(f32::from_le_bytes([c[0], c[1], c[2], c[3]]))),
    }
}

/// Where a slot lives: its atlas and the texel coordinate of its payload voxel (0, 0, 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SlotPlace {
    /// Atlas index.
    pub atlas: u32,
    /// Texel coordinate of the slot's first texel in that atlas.
    pub origin: [u32; 3],
}

/// One atlas: a 3D texture of `grid` slots.
#[derive(Debug)]
pub struct Atlas {
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    /// Slots along x, y, z (x fastest in slot order).
    pub grid: [u32; 3],
    /// The pool slot index of this atlas's slot (0, 0, 0).
    pub first_slot: u32,
}

impl Atlas {
    /// The texture.
    pub fn texture(&self) -> &wgpu::Texture {
        &self.texture
    }

    /// A view of the whole texture.
    pub fn view(&self) -> &wgpu::TextureView {
        &self.view
    }

    fn slots(&self) -> u32 {
        self.grid.iter().product()
    }
}

/// What the pool does with an uploaded brick.
#[must_use]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Upload {
    /// A uniform brick: no slot, its value belongs in the page table.
    Uniform(f32),
    /// Already resident in this slot (now pinned for the frame).
    Resident(u32),
    /// Written into `slot`, which held `evicted` before (whose page entry must now say not
    /// resident).
    Uploaded {
        /// The slot written.
        slot: u32,
        /// The brick that lost the slot.
        evicted: Option<BrickKey>,
    },
    /// Every slot is pinned by the current frame: nothing was written.
    Full,
}

/// Counters of a pool's life.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PoolStats {
    /// Bricks written into slots.
    pub uploads: u64,
    /// Texel bytes written.
    pub bytes_uploaded: u64,
    /// Bricks that lost their slot to another.
    pub evictions: u64,
    /// Uploads of bricks already resident.
    pub hits: u64,
    /// Uploads refused because every slot was pinned.
    pub full: u64,
}

#[derive(Clone, Copy, Debug, Default)]
struct SlotState {
    key: Option<BrickKey>,
    referenced: bool,
    /// The frame that pinned it (0: never).
    pinned: u64,
}

/// The GPU-side layout of the pool a shader reads (a uniform buffer; see `shader::POOL_WGSL`).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PoolInfo {
    /// 0: slot edge in texels, `B + 2A`.
    pub edge: u32,
    /// 4: atlases in use.
    pub atlas_count: u32,
    /// 8: texel → data scale.
    pub scale: f32,
    /// 12: texel → data offset.
    pub offset: f32,
    /// 16: one per atlas (unused ones zero).
    pub atlases: [AtlasInfo; MAX_ATLASES],
}

/// One atlas in [`PoolInfo`] (WGSL: `grid: vec3<u32>, first_slot: u32, inv_extent: vec3<f32>`).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct AtlasInfo {
    /// 0: slots along x, y, z.
    pub grid: [u32; 3],
    /// 12: pool slot index of slot (0, 0, 0).
    pub first_slot: u32,
    /// 16: 1 / texel extent per axis (normalized texture coordinates).
    pub inv_extent: [f32; 3],
    /// 28: zero.
    pub pad: u32,
}

const _: () = {
    assert!(size_of::<AtlasInfo>() == 32);
    assert!(size_of::<PoolInfo>() == 16 + 32 * MAX_ATLASES);
};

/// Decoded bricks on the GPU: atlases, slot bookkeeping and upload counters.
#[derive(Debug)]
pub struct BrickPool {
    edge: u32,
    format: TexelFormat,
    atlases: Vec<Atlas>,
    slots: Vec<SlotState>,
    resident: HashMap<BrickKey, u32>,
    free: Vec<u32>,
    hand: usize,
    frame: u64,
    budget: u64,
    stats: PoolStats,
    staging: Vec<u8>,
}

/// Slots of an atlas holding at most `n` slots with at most `cap` per axis: the grid with the
/// largest product (most cubic among equals).
fn atlas_grid(n: u64, cap: u64) -> [u32; 3] {
    let mut best = ([1u64, 1, 1], 0u64, u64::MAX);
    let cap = cap.min(n).max(1);
    for z in 1..=cap {
        for y in z..=cap {
            if y * z > n {
                break;
            }
            let x = (n / (y * z)).min(cap).max(y);
            if x * y * z > n {
                continue;
            }
            let p = x * y * z;
            let spread = x - z;
            if p > best.1 || (p == best.1 && spread < best.2) {
                best = ([x, y, z], p, spread);
            }
        }
    }
    best.0.map(|v| v as u32)
}

impl BrickPool {
    /// A pool for the bricks of `layout` in texels of `format` (from [`TexelFormat::choose`])
    /// in at most `budget` bytes of texture memory, on `gpu`.
    pub fn new(gpu: &Gpu, layout: &Layout, format: TexelFormat, budget: u64) -> Result<BrickPool> {
        let edge = layout.payload_edge();
        let adapter = gpu.summary().label();
        let max3d = u64::from(gpu.limits().max_texture_dimension_3d);
        let e = edge as u64;
        let slot_bytes = e
            .checked_pow(3)
            .and_then(|v| v.checked_mul(format.texel_bytes() as u64))
            .ok_or_else(|| GpuError::Overflow {
                what: "a pool slot's size",
                detail: format!("edge {edge}"),
            })?;
        if e > max3d {
            return Err(GpuError::Unsupported {
                adapter,
                message: format!(
                    "a brick payload of {edge}³ voxels exceeds the largest 3D texture \
                     ({max3d}³): build the store with a smaller --brick"
                ),
            });
        }
        // One brick is written by one write_texture call, which stages its bytes in a buffer.
        if slot_bytes > gpu.limits().max_buffer_size {
            return Err(GpuError::Unsupported {
                adapter,
                message: format!(
                    "one brick's {slot_bytes} texel bytes exceed the adapter's largest buffer \
                     ({} bytes): build the store with a smaller --brick",
                    gpu.limits().max_buffer_size
                ),
            });
        }
        let wanted = budget / slot_bytes;
        if wanted == 0 {
            return Err(GpuError::BudgetTooSmall {
                budget,
                edge,
                format: format.name(),
                slot_bytes,
                min_mib: slot_bytes.div_ceil(1 << 20),
            });
        }
        // Slot indices must fit the page table's slot field.
        let wanted = wanted.min(u64::from(crate::page::MAX_SLOTS));
        let cap = max3d / e;
        let mut grids = Vec::new();
        let mut left = wanted;
        while left > 0 && grids.len() < MAX_ATLASES {
            // Another atlas only for more than a tenth of the slots: with one, the ray caster
            // samples one texture (no switch per sample, which costs every lane every case on a
            // SIMD software adapter), for at most a tenth fewer slots.
            if !grids.is_empty() && left * 10 <= wanted {
                break;
            }
            let g = atlas_grid(left.min(cap.pow(3)), cap);
            left -= g.iter().map(|&v| u64::from(v)).product::<u64>();
            grids.push(g);
        }
        let mut atlases = Vec::with_capacity(grids.len());
        let mut first = 0u32;
        for (i, grid) in grids.into_iter().enumerate() {
            let size = wgpu::Extent3d {
                width: grid[0] * edge as u32,
                height: grid[1] * edge as u32,
                depth_or_array_layers: grid[2] * edge as u32,
            };
            let label = format!("brick pool atlas {i}");
            let texture = gpu.scoped("creating the brick pool", |d| {
                d.create_texture(&wgpu::TextureDescriptor {
                    label: Some(&label),
                    size,
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D3,
                    format: format.format,
                    usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                    view_formats: &[],
                })
            })?;
            let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
            let atlas = Atlas {
                texture,
                view,
                grid,
                first_slot: first,
            };
            first += atlas.slots();
            atlases.push(atlas);
        }
        let count = first;
        Ok(BrickPool {
            edge: edge as u32,
            format,
            atlases,
            slots: vec![SlotState::default(); count as usize],
            resident: HashMap::new(),
            free: (0..count).rev().collect(),
            hand: 0,
            frame: 1,
            budget,
            stats: PoolStats::default(),
            staging: Vec::new(),
        })
    }

    /// The texel format and value mapping.
    pub fn format(&self) -> &TexelFormat {
        &self.format
    }

    /// Slot edge in texels (`B + 2A`).
    pub fn edge(&self) -> u32 {
        self.edge
    }

    /// Number of slots.
    pub fn slot_count(&self) -> u32 {
        self.slots.len() as u32
    }

    /// The atlases.
    pub fn atlases(&self) -> &[Atlas] {
        &self.atlases
    }

    /// The budget the pool was made for, in bytes.
    pub fn budget(&self) -> u64 {
        self.budget
    }

    /// Texture bytes of all atlases (never above [`BrickPool::budget`]).
    pub fn pool_bytes(&self) -> u64 {
        let slot = u64::from(self.edge).pow(3) * self.format.texel_bytes() as u64;
        self.slots.len() as u64 * slot
    }

    /// The counters.
    pub fn stats(&self) -> PoolStats {
        self.stats
    }

    /// Bricks now resident.
    pub fn resident_count(&self) -> usize {
        self.resident.len()
    }

    /// The slot holding `key`, if resident (no side effect).
    pub fn slot_of(&self, key: BrickKey) -> Option<u32> {
        self.resident.get(&key).copied()
    }

    /// The brick in `slot`.
    pub fn key_of(&self, slot: u32) -> Option<BrickKey> {
        self.slots.get(slot as usize).and_then(|s| s.key)
    }

    /// Where `slot` lives.
    pub fn place(&self, slot: u32) -> Option<SlotPlace> {
        let (i, a) = self
            .atlases
            .iter()
            .enumerate()
            .find(|(_, a)| slot >= a.first_slot && slot < a.first_slot + a.slots())?;
        let s = slot - a.first_slot;
        let [gx, gy, _] = a.grid;
        let c = [s % gx, s / gx % gy, s / (gx * gy)];
        Some(SlotPlace {
            atlas: i as u32,
            origin: c.map(|v| v * self.edge),
        })
    }

    /// The uniform block a shader reads the pool's layout from.
    pub fn info(&self) -> PoolInfo {
        let mut atlases = [AtlasInfo::zeroed(); MAX_ATLASES];
        for (info, a) in atlases.iter_mut().zip(&self.atlases) {
            *info = AtlasInfo {
                grid: a.grid,
                first_slot: a.first_slot,
                inv_extent: a.grid.map(|g| 1.0 / (g * self.edge) as f32),
                pad: 0,
            };
        }
        PoolInfo {
            edge: self.edge,
            atlas_count: self.atlases.len() as u32,
            scale: self.format.scale,
            offset: self.format.offset,
            atlases,
        }
    }

    /// Starts a frame: the pins of earlier frames lapse.
    pub fn begin_frame(&mut self) {
        self.frame += 1;
    }

    /// Pins `key`'s slot for the current frame (and marks it used); `None` when not resident.
    pub fn pin(&mut self, key: BrickKey) -> Option<u32> {
        let slot = self.slot_of(key)?;
        let s = &mut self.slots[slot as usize];
        s.pinned = self.frame;
        s.referenced = true;
        Some(slot)
    }

    /// Frees `key`'s slot (whatever the pins); returns it.
    pub fn evict(&mut self, key: BrickKey) -> Option<u32> {
        let slot = self.resident.remove(&key)?;
        self.slots[slot as usize] = SlotState::default();
        self.free.push(slot);
        Some(slot)
    }

    /// A slot to write: a free one, else CLOCK's next unpinned, unreferenced one.
    fn victim(&mut self) -> Option<u32> {
        if let Some(s) = self.free.pop() {
            return Some(s);
        }
        let n = self.slots.len();
        // Two sweeps: the first may only clear reference bits.
        for _ in 0..2 * n {
            let i = self.hand;
            self.hand = (self.hand + 1) % n;
            let s = &mut self.slots[i];
            if s.pinned == self.frame {
                continue;
            }
            if s.referenced {
                s.referenced = false;
                continue;
            }
            return Some(i as u32);
        }
        None
    }

    /// Puts `brick` on the GPU (pinned for the current frame) unless it is uniform or already
    /// resident. The brick must be of the store the pool was made for (type and payload edge).
    pub fn upload(&mut self, gpu: &Gpu, brick: &Brick) -> Result<Upload> {
        let key = brick.key();
        if brick.scalar() != self.format.scalar || brick.place().edge != self.edge as usize {
            return Err(GpuError::BrickMismatch {
                key,
                detail: format!(
                    "{} voxels in {}³ payloads, the pool holds {} in {}³",
                    brick.scalar().name(),
                    brick.place().edge,
                    self.format.scalar.name(),
                    self.edge
                ),
            });
        }
        let Some(payload) = brick.payload_bytes() else {
            let v = brick.uniform_value().unwrap_or(f32::NAN);
            return Ok(Upload::Uniform(v));
        };
        if let Some(slot) = self.pin(key) {
            self.stats.hits += 1;
            return Ok(Upload::Resident(slot));
        }
        let Some(slot) = self.victim() else {
            self.stats.full += 1;
            return Ok(Upload::Full);
        };
        let mut staging = std::mem::take(&mut self.staging);
        self.format.encode(payload, &mut staging);
        let place = self.place(slot).expect("a victim is a slot of the pool");
        let texture = &self.atlases[place.atlas as usize].texture;
        let e = self.edge;
        let row = e * self.format.texel_bytes() as u32;
        let written = gpu.scoped("uploading a brick", |_| {
            gpu.queue().write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d {
                        x: place.origin[0],
                        y: place.origin[1],
                        z: place.origin[2],
                    },
                    aspect: wgpu::TextureAspect::All,
                },
                &staging,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: Some(e),
                },
                wgpu::Extent3d {
                    width: e,
                    height: e,
                    depth_or_array_layers: e,
                },
            );
        });
        let bytes = staging.len() as u64;
        self.staging = staging;
        if let Err(err) = written {
            // A refused write changes no texel: the victim keeps its brick (and its page entry
            // stays true); a free slot goes back to the free list.
            if self.slots[slot as usize].key.is_none() {
                self.free.push(slot);
            }
            return Err(err);
        }
        let evicted = self.slots[slot as usize].key.take();
        if let Some(old) = evicted {
            self.resident.remove(&old);
            self.stats.evictions += 1;
        }
        self.slots[slot as usize] = SlotState {
            key: Some(key),
            referenced: true,
            pinned: self.frame,
        };
        self.resident.insert(key, slot);
        self.stats.uploads += 1;
        self.stats.bytes_uploaded += bytes;
        Ok(Upload::Uploaded { slot, evicted })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atlas_grids_fill_without_exceeding() {
        for (n, cap) in [
            (1, 31),
            (116, 31),
            (1000, 31),
            (29791, 31),
            (7, 2),
            (100, 3),
        ] {
            let g = atlas_grid(n, cap);
            let p: u64 = g.iter().map(|&v| u64::from(v)).product();
            assert!(
                p <= n && g.iter().all(|&v| u64::from(v) <= cap),
                "{n} {cap} {g:?}"
            );
            // With room along every axis, factoring loses at most a few slots (the rest go to
            // the next atlas).
            if cap >= 10 {
                assert!(
                    p * 10 >= n.min(cap.pow(3)) * 9,
                    "{n} {cap} {g:?} holds only {p}"
                );
            }
        }
        assert_eq!(atlas_grid(1000, 31), [10, 10, 10]);
        assert_eq!(atlas_grid(29791, 31), [31, 31, 31]);
        assert_eq!(atlas_grid(7, 2), [2, 2, 1]);
    }

    #[test]
    fn centring_maps_the_range_onto_unit_interval() {
        let (o, s) = centre(ScalarType::F32, Some([-1000.0, 3000.0]));
        assert_eq!((o, s), (1000.0, 2000.0));
        assert_eq!(centre(ScalarType::F32, None), (0.0, 1.0));
        assert_eq!(centre(ScalarType::F32, Some([f64::NAN, 1.0])), (0.0, 1.0));
        assert_eq!(centre(ScalarType::F32, Some([5.0, 5.0])), (5.0, 1.0));
        // f32's whole range: the scale stays finite.
        let (o, s) = centre(ScalarType::F32, Some([-3.4e38, 3.4e38]));
        assert!(o == 0.0 && s.is_finite());
    }

    #[test]
    fn encodings_are_exact_where_documented() {
        let f = |scalar, encoding, format, scale, offset| TexelFormat {
            scalar,
            format,
            encoding,
            scale,
            offset,
        };
        let unorm16 = |out: &[u8], t: &TexelFormat| -> Vec<f32> {
            out.chunks_exact(2)
                .map(|c| t.decode(f32::from(u16::from_le_bytes([c[0], c[1]])) / 65535.0))
                .collect()
        };
        let mut out = Vec::new();
        let i16s: Vec<u8> = [-32768i16, -1, 0, 1, 32767]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let biased = f(
            ScalarType::I16,
            Encoding::I16BiasedUnorm,
            wgpu::TextureFormat::R16Unorm,
            65535.0,
            -32768.0,
        );
        biased.encode(&i16s, &mut out);
        assert_eq!(unorm16(&out, &biased), [-32768.0, -1.0, 0.0, 1.0, 32767.0]);
        // u8 as 257·v: v/255 exactly, for every byte.
        let wide = f(
            ScalarType::U8,
            Encoding::U8AsU16Unorm,
            wgpu::TextureFormat::R16Unorm,
            255.0,
            0.0,
        );
        let bytes: Vec<u8> = (0..=255).collect();
        wide.encode(&bytes, &mut out);
        for (v, b) in unorm16(&out, &wide).into_iter().zip(&bytes) {
            assert!(
                (v - f32::from(*b)).abs() <= 255.0 * f32::EPSILON,
                "{b}: {v}"
            );
        }
        // Every u16 survives unorm's t = v / 65535 and back, to f32 rounding.
        for v in 0..=u16::MAX {
            let t = f32::from(v) / 65535.0;
            assert!((t * 65535.0 - f32::from(v)).abs() <= 0.0079, "{v}");
        }
        // Half: within scale·2⁻¹² of the value over the range.
        let h = f(
            ScalarType::F32,
            Encoding::F16,
            wgpu::TextureFormat::R16Float,
            2000.0,
            1000.0,
        );
        let vals: Vec<f32> = (0..=400)
            .map(|i| -1000.0 + 10.0 * i as f32 + 0.37)
            .collect();
        let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        h.encode(&bytes, &mut out);
        for (c, v) in out.chunks_exact(2).zip(&vals) {
            let t = half::f16::from_le_bytes([c[0], c[1]]).to_f32();
            assert!((h.decode(t) - v).abs() <= h.texel_error() * 1.0001, "{v}");
        }
    }
}
