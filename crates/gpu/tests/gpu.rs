//! The pool and page table on every adapter present: bricks uploaded, a WGSL compute shader finds
//! them through the page table and samples them trilinearly, and the values equal the CPU
//! kernel's within each format's stated tolerance; the budget holds under churn; evicted bricks
//! fall back to their ancestors.
//!
//! Adapters are found at run time. None found: under `CI=true` every test fails with the
//! device's message (which names the fix); elsewhere it says why it skipped and passes.

mod common;
use common::{SERIAL, adapters};

use brickvol_gpu::page::{Resolved, State};
use brickvol_gpu::pool::Encoding;
use brickvol_gpu::{
    BrickPool, Gpu, GpuError, GpuOptions, POOL_WGSL, PageTable, PoolBindings, TexelFormat, Upload,
};
use brickvol_store::{
    Brick, BrickKey, BuildOptions, Layout, NoProgress, Store, StoreOptions, build,
};
use brickvol_volume::{Grid, MemoryReader, Scalar, ScalarType, with_scalar};

/// xorshift64*: deterministic points without a dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

const DIMS: [usize; 3] = [37, 29, 23];
const BRICK: usize = 16;

/// Smooth structure plus noise, spanning the type's range: a ramp, a sphere's distance and
/// per-voxel noise of a quarter of the range.
fn values<T: Scalar>(lo: f64, hi: f64, seed: u64) -> Vec<T> {
    let mut rng = Rng(seed);
    let n = DIMS.iter().product::<usize>();
    (0..n)
        .map(|i| {
            let [x, y, z] = [i % DIMS[0], i / DIMS[0] % DIMS[1], i / (DIMS[0] * DIMS[1])];
            let d =
                ((x as f64 - 18.0).powi(2) + (y as f64 - 14.0).powi(2) + (z as f64 - 11.0).powi(2))
                    .sqrt();
            let u = 0.35 * (x as f64 / 36.0) + 0.4 * (d / 12.0).min(1.0) + 0.25 * rng.unit();
            T::from_f64(lo + (hi - lo) * u.clamp(0.0, 1.0))
        })
        .collect()
}

fn store_of<T: Scalar>(dir: &std::path::Path, values: &[T]) -> Store {
    let grid = Grid {
        dims: DIMS,
        spacing: [1.0; 3],
        origin: [0.0; 3],
    };
    let out = dir.join("v.bvol");
    let mut r = MemoryReader::new(grid, values);
    let opts = BuildOptions {
        brick: BRICK,
        ..Default::default()
    };
    build(&mut r, &out, &opts, &NoProgress).expect("build");
    Store::open_with(
        &out,
        &StoreOptions {
            cache_bytes: 64 << 20,
        },
    )
    .expect("open")
}

/// The store of each type the proof test covers (u8, u16, i16, f32), apron 1.
fn test_store(dir: &std::path::Path, scalar: ScalarType) -> Store {
    match scalar {
        ScalarType::U8 => store_of(dir, &values::<u8>(0.0, 255.0, 1)),
        ScalarType::U16 => store_of(dir, &values::<u16>(0.0, 65535.0, 2)),
        ScalarType::I16 => store_of(dir, &values::<i16>(-32768.0, 32767.0, 3)),
        ScalarType::F32 => store_of(dir, &values::<f32>(-1000.0, 3000.0, 4)),
    }
}

fn all_keys(layout: &Layout) -> Vec<BrickKey> {
    (0..layout.level_count())
        .flat_map(|l| layout.bricks(l))
        .collect()
}

/// A query of the compute shader: level voxel point and level.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Query {
    p: [f32; 3],
    level: u32,
}

/// What the shader wrote for a query.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct Answer {
    value: f32,
    level: u32,
    found: u32,
    pad: u32,
}

const QUERY_WGSL: &str = r"
struct Query { p: vec3<f32>, level: u32 }
struct Answer { value: f32, level: u32, found: u32, pad: u32 }
@group(1) @binding(0) var<storage, read> queries: array<Query>;
@group(1) @binding(1) var<storage, read_write> answers: array<Answer>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let i = id.x;
    if (i >= arrayLength(&queries)) {
        return;
    }
    let q = queries[i];
    let s = pool_sample(q.level, q.p);
    answers[i] = Answer(s.value, s.level, s.found, 0u);
}
";

/// Runs the query shader over `queries` and reads the answers back.
fn run_queries(
    gpu: &Gpu,
    pool: &BrickPool,
    page: &mut PageTable,
    queries: &[Query],
) -> Result<Vec<Answer>, GpuError> {
    let bindings = PoolBindings::new(gpu, pool, page)?;
    let source = format!("{POOL_WGSL}\n{QUERY_WGSL}");
    let (pipeline, group, answers) = gpu.scoped("the query shader", |d| {
        let module = d.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("queries"),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let io = d.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("queries"),
            entries: &[0, 1].map(|b| wgpu::BindGroupLayoutEntry {
                binding: b,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Storage { read_only: b == 0 },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }),
        });
        let layout = d.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("queries"),
            bind_group_layouts: &[Some(&bindings.layout), Some(&io)],
            immediate_size: 0,
        });
        let pipeline = d.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("queries"),
            layout: Some(&layout),
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        let qbuf = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("queries"),
            size: size_of_val(queries) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        gpu.queue()
            .write_buffer(&qbuf, 0, bytemuck::cast_slice(queries));
        let abuf = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("answers"),
            size: (queries.len() * size_of::<Answer>()) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let group = d.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("queries"),
            layout: &io,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: qbuf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: abuf.as_entire_binding(),
                },
            ],
        });
        (pipeline, group, abuf)
    })?;
    gpu.scoped("dispatching the query shader", |d| {
        let mut enc = d.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bindings.bind_group, &[]);
            pass.set_bind_group(1, &group, &[]);
            pass.dispatch_workgroups((queries.len() as u32).div_ceil(64), 1, 1);
        }
        gpu.queue().submit([enc.finish()]);
    })?;
    let bytes = gpu.read_buffer(&answers, "reading the answers")?;
    Ok(bytemuck::pod_collect_to_vec(&bytes))
}

/// The CPU kernel's sample of `brick` at level point `p`, and the range of the 8 corners.
fn cpu_sample(brick: &Brick, p: [f64; 3]) -> (f32, f32) {
    let o = brick.place().origin;
    let q: [f32; 3] = std::array::from_fn(|a| (p[a] - o[a] as f64) as f32);
    with_scalar!(brick.scalar(), T => {
        let v = brick.view::<T>().expect("the store's type");
        let f = q.map(|c| c.floor() as usize);
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for n in 0..8 {
            let c = std::array::from_fn(|a| f[a] + (n >> a & 1));
            let x = v.voxel(c).to_f32();
            lo = lo.min(x);
            hi = hi.max(x);
        }
        (v.sample(q), hi - lo)
    })
}

/// Random level points in the core of `brick` (cells whose 8 corners are in the payload), and
/// every tenth one a voxel centre (weights 0: only the texel's own error).
fn core_points(layout: &Layout, key: BrickKey, n: usize, rng: &mut Rng) -> Vec<[f64; 3]> {
    let core = layout.core(key);
    let dims = layout.level(key.level as usize).expect("level").dims;
    (0..n)
        .map(|i| {
            std::array::from_fn(|a| {
                let lo = core.lo[a] as f64;
                // Up to the core's last voxel, and never past the level's last one.
                let hi = (core.hi[a].min(dims[a]) - 1) as f64;
                let v = lo + (hi - lo) * rng.unit();
                if i % 10 == 0 { v.round() } else { v }
            })
        })
        .collect()
}

/// What the proof test measured for one format.
#[derive(Default, Debug)]
struct Measured {
    /// Max |GPU − CPU|.
    max_err: f32,
    /// The same at voxel centres (weights 0).
    max_err_at_centres: f32,
    /// Max of the error over the corners' range: the filter's effective weight precision.
    max_ratio: f32,
    samples: usize,
}

/// Uploads every brick of `store` into a pool of `format`, samples 40 random core points of
/// each through the page table on the GPU, and compares with the CPU kernel: every sample within
/// [`TexelFormat::sample_error`], and voxel centres (every tenth point) within the texel error
/// and the coordinate's rounding, which shows an inexact encoding.
fn proof(gpu: &Gpu, store: &Store, format: TexelFormat) -> Measured {
    let layout = store.layout().clone();
    let mut pool = BrickPool::new(gpu, &layout, format, 4 << 20).unwrap();
    assert!(pool.pool_bytes() <= 4 << 20);
    let mut page = PageTable::from_store(store).unwrap();
    let mut bricks = Vec::new();
    for key in all_keys(&layout) {
        let brick = store.brick(key).unwrap();
        let up = pool.upload(gpu, &brick).unwrap();
        assert!(
            !matches!(up, Upload::Full),
            "{key}: the pool holds every brick"
        );
        page.apply(key, up).unwrap();
        bricks.push(brick);
    }
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ format.scalar.size() as u64);
    let (mut queries, mut expected) = (Vec::new(), Vec::new());
    for b in &bricks {
        for p in core_points(&layout, b.key(), 40, &mut rng) {
            queries.push(Query {
                p: p.map(|v| v as f32),
                level: b.key().level,
            });
            let (v, r) = cpu_sample(b, p);
            expected.push((b.key(), p, v, r));
        }
    }
    let answers = run_queries(gpu, &pool, &mut page, &queries).unwrap();
    let mut m = Measured::default();
    let mut worst: Option<(f32, String)> = None;
    for ((key, p, want, range), got) in expected.iter().zip(&answers) {
        assert_eq!((got.found, got.level), (1, key.level), "{key} at {p:?}");
        let err = (got.value - want).abs();
        let centre = p.iter().all(|v| v.fract() == 0.0);
        // At a voxel centre the weights are 0 but for the rounding of the normalized texture
        // coordinate: at most 2⁻¹² of a texel in atlases of up to 4096 texels.
        let tol = if centre {
            format.texel_error()
                + 3.0 * range / 4096.0
                + 4.0 * f32::EPSILON * (want.abs() + format.scale.abs() + format.offset.abs())
        } else {
            format.sample_error(*want, *range)
        };
        if err > tol && worst.as_ref().is_none_or(|w| err / tol > w.0) {
            let what = format!(
                "{key} at {p:?}: GPU {} CPU {want} (corner range {range}): error {err} > {tol}",
                got.value
            );
            worst = Some((err / tol, what));
        }
        m.max_err = m.max_err.max(err);
        if centre {
            m.max_err_at_centres = m.max_err_at_centres.max(err);
        }
        if *range > 0.0 {
            m.max_ratio = m.max_ratio.max(err / range);
        }
        m.samples += 1;
    }
    eprintln!(
        "  {} as {}: {} samples, max error {} (at voxel centres {}), max error / corner range \
         {:.6} (2^{:.1}); {} bricks, {} bytes uploaded, pool {} bytes in {} slots",
        format.scalar.name(),
        format.name(),
        m.samples,
        m.max_err,
        m.max_err_at_centres,
        m.max_ratio,
        m.max_ratio.log2(),
        pool.stats().uploads,
        pool.stats().bytes_uploaded,
        pool.pool_bytes(),
        pool.slot_count()
    );
    if let Some((_, what)) = worst {
        panic!(
            "{} as {} on {}: {what}",
            format.scalar.name(),
            format.name(),
            gpu.summary().label()
        );
    }
    gpu.check("the proof test").unwrap();
    m
}

#[test]
fn sampled_through_the_page_table_equals_the_cpu_kernel() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    for (summary, options) in adapters("sampled_through_the_page_table_equals_the_cpu_kernel") {
        let gpu = Gpu::new(&options).expect("open the adapter");
        eprintln!("adapter: {}", summary.describe());
        for scalar in ScalarType::ALL {
            let dir = tempfile::tempdir().unwrap();
            let store = test_store(dir.path(), scalar);
            let range = store.manifest().value_range;
            let compact = TexelFormat::choose(&gpu, scalar, range).unwrap();
            let precise = TexelFormat::choose_precise(&gpu, scalar, range).unwrap();
            let mut done = vec![compact];
            proof(&gpu, &store, compact);
            // The precise u8 format and the fallbacks, where the adapter has them: every format
            // this store may meet on some adapter.
            let others = [wgpu::TextureFormat::R32Float, wgpu::TextureFormat::R16Float]
                .map(|f| forced(&gpu, scalar, range, f));
            for t in std::iter::once(Some(precise)).chain(others).flatten() {
                if !done.contains(&t) {
                    proof(&gpu, &store, t);
                    done.push(t);
                }
            }
        }
    }
}

/// The fallback format `f` for `scalar`, built as `choose` builds it, where the adapter can
/// filter it.
fn forced(
    gpu: &Gpu,
    scalar: ScalarType,
    range: Option<[f64; 2]>,
    f: wgpu::TextureFormat,
) -> Option<TexelFormat> {
    let ff = gpu.adapter().get_texture_format_features(f);
    if !gpu.features().contains(f.required_features())
        || !ff
            .flags
            .contains(wgpu::TextureFormatFeatureFlags::FILTERABLE)
    {
        return None;
    }
    let (encoding, scale, offset) = match f {
        wgpu::TextureFormat::R32Float => (Encoding::F32, 1.0, 0.0),
        _ => {
            let [lo, hi] = range.expect("test stores have a value range");
            (
                Encoding::F16,
                ((hi - lo) * 0.5) as f32,
                ((hi + lo) * 0.5) as f32,
            )
        }
    };
    Some(TexelFormat {
        scalar,
        format: f,
        encoding,
        scale,
        offset,
    })
}

#[test]
fn budget_holds_under_churn_and_evicted_bricks_fall_back_to_ancestors() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    for (summary, options) in
        adapters("budget_holds_under_churn_and_evicted_bricks_fall_back_to_ancestors")
    {
        let gpu = Gpu::new(&options).expect("open the adapter");
        let dir = tempfile::tempdir().unwrap();
        let store = test_store(dir.path(), ScalarType::U16);
        let layout = store.layout().clone();
        let keys: Vec<BrickKey> = all_keys(&layout)
            .into_iter()
            .filter(|k| store.record(*k).is_some_and(|r| !r.is_uniform()))
            .collect();
        assert!(keys.len() >= 8, "{} bricks with payloads", keys.len());
        let u16_format = TexelFormat::choose(&gpu, ScalarType::U16, None).unwrap();
        let slot_bytes = (layout.payload_edge() as u64).pow(3) * u16_format.texel_bytes() as u64;
        // Budgets of 1 to 5 slots and a half: never above the budget, whole slots only.
        for budget in [1, 2, 3, 5].map(|s| s * slot_bytes + slot_bytes / 2) {
            let mut pool = BrickPool::new(&gpu, &layout, u16_format, budget).unwrap();
            assert!(
                pool.pool_bytes() <= budget,
                "{} > {budget}",
                pool.pool_bytes()
            );
            assert_eq!(pool.slot_count() as u64, budget / slot_bytes);
            let mut page = PageTable::from_store(&store).unwrap();
            let mut rng = Rng(budget);
            for _frame in 0..12 {
                pool.begin_frame();
                for _ in 0..4 {
                    let key = keys[(rng.next() % keys.len() as u64) as usize];
                    let up = pool.upload(&gpu, &store.brick(key).unwrap()).unwrap();
                    page.apply(key, up).unwrap();
                    assert!(pool.pool_bytes() <= budget);
                    assert!(pool.resident_count() <= pool.slot_count() as usize);
                }
                // The page table says resident exactly for the pool's bricks.
                for &k in &keys {
                    let resident = matches!(page.entry(k).unwrap().state, State::Resident(_));
                    assert_eq!(resident, pool.slot_of(k).is_some(), "{k}");
                    if let Some(s) = pool.slot_of(k) {
                        assert_eq!(page.entry(k).unwrap().state, State::Resident(s));
                    }
                }
            }
            // A frame that pins every slot: the next upload is refused, not forced.
            pool.begin_frame();
            let full_before = pool.stats().full;
            let mut pinned = 0;
            let mut outcome = None;
            for &k in &keys {
                let up = pool.upload(&gpu, &store.brick(k).unwrap()).unwrap();
                if up == Upload::Full {
                    outcome = Some(k);
                    break;
                }
                page.apply(k, up).unwrap();
                pinned += 1;
            }
            assert_eq!(pinned, pool.slot_count() as usize, "{}", summary.label());
            assert!(outcome.is_some(), "more bricks than slots");
            assert_eq!(pool.stats().full, full_before + 1);
            let s = pool.stats();
            assert_eq!(
                s.bytes_uploaded,
                s.uploads * slot_bytes,
                "every upload writes one slot"
            );
        }

        // Eviction seen by the shader: level-0 bricks whose slot went to another brick sample
        // their resident parent (or the coarsest brick) at the same point.
        let mut pool = BrickPool::new(&gpu, &layout, u16_format, 3 * slot_bytes).unwrap();
        let mut page = PageTable::from_store(&store).unwrap();
        let top = layout.level_count() - 1;
        let coarse: Vec<BrickKey> = keys
            .iter()
            .copied()
            .filter(|k| k.level as usize == top)
            .collect();
        let fine: Vec<BrickKey> = keys.iter().copied().filter(|k| k.level == 0).collect();
        for &k in coarse.iter().chain(&fine) {
            pool.begin_frame();
            if !coarse.is_empty() {
                pool.pin(coarse[0]);
            }
            let up = pool.upload(&gpu, &store.brick(k).unwrap()).unwrap();
            page.apply(k, up).unwrap();
        }
        let evicted: Vec<BrickKey> = fine
            .iter()
            .copied()
            .filter(|k| pool.slot_of(*k).is_none())
            .collect();
        assert!(
            !evicted.is_empty(),
            "three slots cannot hold every level-0 brick"
        );
        let mut rng = Rng(7);
        let mut queries = Vec::new();
        let mut expected = Vec::new();
        for &k in &evicted {
            let Resolved::Resident { key: anc, .. } = page.resolve(k) else {
                panic!("{k}: the coarsest brick is resident");
            };
            assert_ne!(anc, k, "an evicted brick reports not resident");
            assert_eq!(page.entry(k).unwrap().state, State::NotResident);
            for p in core_points(&layout, k, 10, &mut rng) {
                let pa = Layout::level0_to_level(anc.level as usize, Layout::level_to_level0(0, p));
                let (v, r) = cpu_sample(&store.brick(anc).unwrap(), pa);
                queries.push(Query {
                    p: p.map(|v| v as f32),
                    level: 0,
                });
                expected.push((anc, v, r));
            }
        }
        let answers = run_queries(&gpu, &pool, &mut page, &queries).unwrap();
        for ((anc, want, range), got) in expected.iter().zip(&answers) {
            assert_eq!((got.found, got.level), (1, anc.level));
            // The shader's point in the ancestor is (p − ½)/2 per level, in f32.
            let tol = pool.format().sample_error(*want, *range) + 1e-3 * range.max(1.0);
            assert!(
                (got.value - want).abs() <= tol,
                "{anc}: GPU {} CPU {want}",
                got.value
            );
        }
        gpu.check("the eviction test").unwrap();
    }
}

#[test]
fn a_budget_below_one_slot_and_a_foreign_brick_are_errors() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let Some((_, options)) = adapters("a_budget_below_one_slot_and_a_foreign_brick_are_errors")
        .into_iter()
        .next()
    else {
        return;
    };
    let gpu = Gpu::new(&options).expect("open the adapter");
    let dir = tempfile::tempdir().unwrap();
    let store = test_store(dir.path(), ScalarType::U8);
    let u8_format = TexelFormat::choose(&gpu, ScalarType::U8, None).unwrap();
    let e = BrickPool::new(&gpu, store.layout(), u8_format, 1000).unwrap_err();
    assert!(matches!(e, GpuError::BudgetTooSmall { .. }), "{e}");
    assert!(e.to_string().contains("--gpu-budget"), "{e}");
    // A u16 pool refuses a u8 store's brick.
    let u16_format = TexelFormat::choose(&gpu, ScalarType::U16, None).unwrap();
    let mut pool = BrickPool::new(&gpu, store.layout(), u16_format, 1 << 20).unwrap();
    let key = all_keys(store.layout())
        .into_iter()
        .find(|k| store.record(*k).is_some_and(|r| !r.is_uniform()))
        .unwrap();
    let e = pool.upload(&gpu, &store.brick(key).unwrap()).unwrap_err();
    assert!(matches!(e, GpuError::BrickMismatch { .. }), "{e}");
    // A validation error is an error, not a panic: a texture past the adapter's 3D limit.
    let too_big = gpu.limits().max_texture_dimension_3d + 1;
    let r = gpu.scoped("a deliberately invalid texture", |d| {
        d.create_texture(&wgpu::TextureDescriptor {
            label: None,
            size: wgpu::Extent3d {
                width: too_big,
                height: 1,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D3,
            format: wgpu::TextureFormat::R8Unorm,
            usage: wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        })
    });
    assert!(matches!(r, Err(GpuError::Validation { .. })), "{r:?}");
    // Outside a scope the handler keeps it for the next check.
    let _ = gpu.device().create_texture(&wgpu::TextureDescriptor {
        label: None,
        size: wgpu::Extent3d {
            width: too_big,
            height: 1,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D3,
        format: wgpu::TextureFormat::R8Unorm,
        usage: wgpu::TextureUsages::TEXTURE_BINDING,
        view_formats: &[],
    });
    assert!(matches!(
        gpu.check("after"),
        Err(GpuError::Validation { .. })
    ));
    gpu.check("after").unwrap();
}

#[test]
fn an_unknown_adapter_lists_the_ones_there() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    if adapters("an_unknown_adapter_lists_the_ones_there").is_empty() {
        return;
    }
    let e = Gpu::new(&GpuOptions {
        backends: None,
        adapter: Some("no-such-gpu-9000".into()),
    })
    .unwrap_err();
    assert!(matches!(e, GpuError::NoMatchingAdapter { .. }), "{e}");
    assert!(e.to_string().contains("no-such-gpu-9000"), "{e}");
}
