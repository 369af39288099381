//! GPU against CPU frame time on one scene: the CT phantom at 256³ (i16, 32³ bricks), DVR with
//! the `ct-bone` preset, shaded, 512² pixels, step 0.5, on every adapter present, with the
//! PSNR of each GPU image against the CPU one.
//!
//! ```sh
//! cargo run --release -p brickvol-gpu --example bench_render [-- DIMS SIZE]
//! ```
//! Each renderer draws a cold frame (bricks decoded and uploaded; the GPU's includes its passes)
//! and then three warm frames (same cut, everything resident: one pass); the median warm frame
//! is reported, labelled with the adapter.

use std::sync::Arc;
use std::time::Instant;

use brickvol_gpu::device::backend_name;
use brickvol_gpu::{Gpu, GpuOptions, GpuRenderOptions, GpuRenderer, list_adapters};
use brickvol_render::{Aabb, Camera, Image, Projection, RenderOptions, TransferFunction};
use brickvol_store::{BuildOptions, NoProgress, Store, StoreOptions, build};

fn psnr(a: &Image, b: &Image) -> f64 {
    let se: f64 = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .flat_map(|(p, q)| (0..3).map(move |c| f64::from(p[c] - q[c]).powi(2)))
        .sum();
    let mse = se / (a.pixels.len() * 3) as f64;
    -10.0 * mse.log10()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse())
        .collect::<Result<_, _>>()?;
    let n = args.first().copied().unwrap_or(256);
    let size = args.get(1).copied().unwrap_or(512) as u32;
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("ct.bvol");
    let t = Instant::now();
    let mut r = brickvol_synthetic::dataset("ct-phantom", Some([n, n, n]), 0)?;
    build(
        r.as_mut(),
        &out,
        &BuildOptions {
            brick: 32,
            ..Default::default()
        },
        &NoProgress,
    )?;
    let store = Arc::new(Store::open_with(
        &out,
        &StoreOptions {
            cache_bytes: 1 << 30,
        },
    )?);
    println!(
        "ct-phantom {n}³ i16 built in {:.1} s; {size}² DVR ct-bone, shaded, step 0.5",
        t.elapsed().as_secs_f64()
    );
    let range = store.manifest().value_range.expect("a value range");
    let tf = TransferFunction::preset("ct-bone", [range[0] as f32, range[1] as f32])?;
    let cam = Camera::orbit(
        &Aabb::of_grid(store.layout().grid()),
        30.0,
        15.0,
        1.0,
        Projection::Perspective { fov_y_deg: 30.0 },
        [size, size],
    )?;
    let opts = RenderOptions::default();

    let t = Instant::now();
    let (cpu, _) = brickvol_render::render(&store, &cam, &tf, &opts)?;
    let cold = t.elapsed().as_secs_f64();
    let warm = median(
        (0..3)
            .map(|_| {
                let t = Instant::now();
                brickvol_render::render(&store, &cam, &tf, &opts).map(|_| t.elapsed().as_secs_f64())
            })
            .collect::<Result<_, _>>()?,
    );
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    println!(
        "| renderer | adapter | cold frame s | warm frame s | GPU s (timestamps) | passes | PSNR vs CPU |"
    );
    println!("|---|---|---|---|---|---|---|");
    println!("| CPU ray caster | {cores} threads | {cold:.3} | {warm:.3} | – | – | – |");

    for a in list_adapters(&GpuOptions::default()) {
        let options = GpuOptions {
            backends: Some(a.backend.into()),
            adapter: Some(format!("{}:{}", backend_name(a.backend), a.name)),
        };
        let gpu = Gpu::new(&options)?;
        let t = Instant::now();
        let mut r = GpuRenderer::new(gpu, store.clone(), GpuRenderOptions::default())?;
        let setup = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let (img, st) = r.frame(&cam, &tf, &opts, true)?;
        let cold = t.elapsed().as_secs_f64();
        let mut warm = Vec::new();
        let mut gpu_s = Vec::new();
        for _ in 0..3 {
            let t = Instant::now();
            let (_, s) = r.frame(&cam, &tf, &opts, true)?;
            warm.push(t.elapsed().as_secs_f64());
            gpu_s.extend(s.gpu_seconds);
        }
        let g = if gpu_s.is_empty() {
            "–".to_owned()
        } else {
            format!("{:.3}", median(gpu_s))
        };
        println!(
            "| GPU ray caster | {} (setup {setup:.1} s) | {cold:.3} | {:.3} | {g} | {} | {:.1} dB |",
            a.label(),
            median(warm),
            st.frames,
            psnr(&img, &cpu)
        );
    }
    Ok(())
}
