//! `brickvol iso`: the isosurface of a store level as a mesh file, with statistics: the active
//! bricks from the index, each decoded once through the bounded cache and polygonised in
//! parallel, one mesh with shared vertices across bricks.

use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use brickvol_iso::{IsoOptions, IsoStats, Method, active_bricks, isosurface};
use brickvol_store::Store;

use crate::cli::{IsoArgs, IsoMethod};
use crate::output::Output;

pub fn run(args: &IsoArgs) -> Result<ExitCode> {
    if !args.iso.is_finite() {
        bail!("--iso {}: give a finite isovalue in data units", args.iso);
    }
    if args.repeat == 0 {
        bail!("--repeat 0: give a number of runs ≥ 1");
    }
    let out = match &args.output {
        Some(path) => {
            let format = brickvol_iso::write::MeshFormat::from_path(path, args.ascii)
                .with_context(|| format!("-o {}", path.display()))?;
            Some((Output::from_store(path, "-o", &args.store)?, format))
        }
        None => None,
    };
    if let Some(t) = args.tolerance
        && !(t.is_finite() && t >= 0.0)
    {
        bail!("--tolerance {t}: give an error in data units ≥ 0");
    }
    let cache_bytes = args
        .cache
        .checked_mul(1 << 20)
        .filter(|&b| b > 0)
        .with_context(|| format!("--cache {}: give a positive number of MiB", args.cache))?;
    if let Some(n) = args.threads {
        if n == 0 {
            bail!("--threads 0: give at least one thread");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("cannot start the worker threads")?;
    }
    let store = super::open_store(&args.store, cache_bytes)?;
    let level = match (args.level, args.tolerance) {
        (Some(l), _) => {
            super::check_level(&store, &args.store, l)?;
            l
        }
        (None, Some(t)) => level_for_tolerance(&store, args.iso, t),
        (None, None) => 0,
    };
    let options = IsoOptions {
        iso: args.iso,
        method: match args.method {
            IsoMethod::Mc33 => Method::Mc33,
            IsoMethod::McClassic => Method::McClassic,
            IsoMethod::Tetra => Method::Tetra,
        },
        level,
        normals: !args.no_normals,
        cull: true,
    };
    let mut runs = Vec::with_capacity(args.repeat);
    let mut last = None;
    for _ in 0..args.repeat {
        let (mesh, stats) = isosurface(&store, &options).with_context(|| {
            format!("cannot extract the isosurface of {}", args.store.display())
        })?;
        runs.push(stats.seconds);
        last = Some((mesh, stats));
    }
    let (mesh, stats) = last.expect("at least one run");
    let warm: Vec<f64> = if runs.len() > 1 {
        runs[1..].to_vec()
    } else {
        runs.clone()
    };
    let median = median(&warm);

    let mut bytes_written = None;
    let t_write = std::time::Instant::now();
    if let Some((out, format)) = out {
        let path = args.output.as_ref().expect("an output");
        out.write_with(|w| {
            brickvol_iso::write::write_mesh(&mesh, format, w).map_err(std::io::Error::other)
        })?;
        bytes_written = std::fs::metadata(path).ok().map(|m| m.len());
    }
    let write_seconds = t_write.elapsed().as_secs_f64();
    let topo = mesh.topology();
    let cache = store.cache().stats();
    if args.json {
        let mut v = serde_json::to_value(&stats)?;
        let o = v.as_object_mut().expect("an object");
        o.insert("runs".into(), serde_json::json!(runs));
        o.insert("median_seconds".into(), serde_json::json!(median));
        o.insert(
            "threads".into(),
            serde_json::json!(rayon::current_num_threads()),
        );
        o.insert("topology".into(), serde_json::to_value(topo)?);
        o.insert("euler".into(), serde_json::json!(topo.euler));
        o.insert(
            "closed".into(),
            serde_json::json!(topo.is_closed_manifold()),
        );
        o.insert(
            "edge_manifold".into(),
            serde_json::json!(topo.non_manifold_edges == 0),
        );
        o.insert("area".into(), serde_json::json!(mesh.area()));
        o.insert("volume".into(), serde_json::json!(mesh.volume()));
        o.insert("write_seconds".into(), serde_json::json!(write_seconds));
        o.insert("bytes_written".into(), serde_json::json!(bytes_written));
        o.insert(
            "cache_resident_bytes".into(),
            serde_json::json!(cache.resident_bytes),
        );
        o.insert("cache_evictions".into(), serde_json::json!(cache.evictions));
        o.insert("cache_hit_rate".into(), serde_json::json!(cache.hit_rate()));
        o.insert(
            "peak_rss_bytes".into(),
            serde_json::json!(super::build::peak_rss()),
        );
        o.insert("cache_budget_bytes".into(), serde_json::json!(cache_bytes));
        o.insert(
            "output".into(),
            serde_json::json!(args.output.as_ref().map(|p| p.display().to_string())),
        );
        println!("{}", serde_json::to_string(&v)?);
    } else {
        print_summary(args, &stats, median, &topo, bytes_written);
    }
    Ok(ExitCode::SUCCESS)
}

/// The coarsest level at which every brick the surface can cross has an error bound ≤ `tol`.
fn level_for_tolerance(store: &Store, iso: f32, tol: f64) -> usize {
    (0..store.level_count())
        .rev()
        .find(|&l| {
            let (bricks, _) = active_bricks(store, l, iso);
            bricks
                .iter()
                .filter_map(|&k| store.record(k))
                .all(|r| f64::from(r.error_max) <= tol)
        })
        .unwrap_or(0)
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}

fn print_summary(
    args: &IsoArgs,
    s: &IsoStats,
    median: f64,
    topo: &brickvol_iso::Topology,
    bytes: Option<u64>,
) {
    println!(
        "{} at {} (level {}, {}): {} triangles, {} vertices in {:.3} s{}",
        args.store.display(),
        s.iso,
        s.level,
        s.method,
        s.triangles,
        s.vertices,
        median,
        if args.repeat > 1 {
            " (median of the warm runs)"
        } else {
            ""
        }
    );
    println!(
        "  bricks: {} visited, {} skipped from the index, {} empty, of {}; cells: {} classified, {} trimmed, {} with triangles, {} tunnels",
        s.bricks_visited,
        s.bricks_skipped,
        s.bricks_empty,
        s.bricks_total,
        s.cells.cells_classified,
        s.cells.cells_trimmed,
        s.cells.cells_active,
        s.cells.tunnels
    );
    println!(
        "  phases: cut {:.3} s, extract {:.3} s, merge {:.3} s",
        s.phases.cut, s.phases.extract, s.phases.merge
    );
    let shape = if topo.is_closed_manifold() {
        format!("closed, Euler characteristic {}", topo.euler)
    } else {
        format!(
            "open: {} boundary edges, {} non-manifold",
            topo.boundary_edges, topo.non_manifold_edges
        )
    };
    println!("  surface: {shape}");
    if let (Some(p), Some(b)) = (&args.output, bytes) {
        println!("  wrote {} ({:.1} MB)", p.display(), b as f64 / 1e6);
    }
}
