//! The WGSL side of the pool and page table: [`POOL_WGSL`] declares bind group 0 (page table,
//! pool layout, sampler, atlases) and the functions that find and sample a brick; a shader is
//! that source followed by its own, which uses bind groups 1 and up.
//!
//! `pool_sample(level, p)` samples level `level` at level voxel point `p` from the brick whose
//! core holds `p`, or from its nearest resident (or uniform) ancestor, as
//! [`crate::PageTable::resolve`] does on the host.

use crate::device::Gpu;
use crate::error::Result;
use crate::page::PageTable;
use crate::pool::{BrickPool, MAX_ATLASES};

/// The WGSL of bind group 0 and its functions (`pool_sample`, `pool_sample_slot`, `page_word`).
pub const POOL_WGSL: &str = include_str!("wgsl/pool.wgsl");

/// The layout of bind group 0: page table (storage, read), pool layout (uniform), a linear
/// clamping sampler and [`MAX_ATLASES`] filterable 3D textures, visible to compute and fragment
/// shaders.
pub fn pool_bind_group_layout(gpu: &Gpu) -> Result<wgpu::BindGroupLayout> {
    let vis = wgpu::ShaderStages::COMPUTE | wgpu::ShaderStages::FRAGMENT;
    let mut entries = vec![
        wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: vis,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only: true },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        },
        wgpu::BindGroupLayoutEntry {
            binding: 1,
            visibility: vis,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        },
        wgpu::BindGroupLayoutEntry {
            binding: 2,
            visibility: vis,
            ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
            count: None,
        },
    ];
    for i in 0..MAX_ATLASES as u32 {
        entries.push(wgpu::BindGroupLayoutEntry {
            binding: 3 + i,
            visibility: vis,
            ty: wgpu::BindingType::Texture {
                sample_type: wgpu::TextureSampleType::Float { filterable: true },
                view_dimension: wgpu::TextureViewDimension::D3,
                multisampled: false,
            },
            count: None,
        });
    }
    gpu.scoped("creating the pool's bind group layout", |d| {
        d.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("pool"),
            entries: &entries,
        })
    })
}

/// The sampler the pool is read with: trilinear, clamped to the edge.
pub fn pool_sampler(gpu: &Gpu) -> Result<wgpu::Sampler> {
    gpu.scoped("creating the pool's sampler", |d| {
        d.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("pool"),
            address_mode_u: wgpu::AddressMode::ClampToEdge,
            address_mode_v: wgpu::AddressMode::ClampToEdge,
            address_mode_w: wgpu::AddressMode::ClampToEdge,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            mipmap_filter: wgpu::MipmapFilterMode::Nearest,
            ..Default::default()
        })
    })
}

/// The resources of bind group 0 for `pool` and `page` (synced first, so the page table's
/// buffer exists). Atlas bindings the pool does not use repeat its first atlas.
pub struct PoolBindings {
    /// Bind group 0.
    pub bind_group: wgpu::BindGroup,
    /// Its layout (for pipeline layouts).
    pub layout: wgpu::BindGroupLayout,
    /// The uniform buffer of [`crate::pool::PoolInfo`].
    pub info: wgpu::Buffer,
    /// The sampler.
    pub sampler: wgpu::Sampler,
}

impl PoolBindings {
    /// Bind group 0 of `pool` and `page`. The bind group names the page table's buffer: make
    /// it again if that buffer is re-created (after a failed [`PageTable::sync`]).
    pub fn new(gpu: &Gpu, pool: &BrickPool, page: &mut PageTable) -> Result<PoolBindings> {
        page.sync(gpu)?;
        let layout = pool_bind_group_layout(gpu)?;
        let sampler = pool_sampler(gpu)?;
        let info_data = pool.info();
        let info = gpu.scoped("creating the pool's layout buffer", |d| {
            let b = d.create_buffer(&wgpu::BufferDescriptor {
                label: Some("pool info"),
                size: size_of::<crate::pool::PoolInfo>() as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            gpu.queue()
                .write_buffer(&b, 0, bytemuck::bytes_of(&info_data));
            b
        })?;
        let page_buffer = page.buffer().expect("synced above");
        let atlases = pool.atlases();
        let view = |i: usize| atlases.get(i).unwrap_or(&atlases[0]).view();
        let mut entries = vec![
            wgpu::BindGroupEntry {
                binding: 0,
                resource: page_buffer.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: info.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 2,
                resource: wgpu::BindingResource::Sampler(&sampler),
            },
        ];
        for i in 0..MAX_ATLASES {
            entries.push(wgpu::BindGroupEntry {
                binding: 3 + i as u32,
                resource: wgpu::BindingResource::TextureView(view(i)),
            });
        }
        let bind_group = gpu.scoped("creating the pool's bind group", |d| {
            d.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("pool"),
                layout: &layout,
                entries: &entries,
            })
        })?;
        Ok(PoolBindings {
            bind_group,
            layout,
            info,
            sampler,
        })
    }
}
