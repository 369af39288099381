//! `brickvol iso`: the isosurface of a store level as a mesh file, with statistics: the active
//! bricks from the index, each decoded once through the bounded cache and polygonised in
//! parallel, one mesh with shared vertices across bricks.

use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use brickvol_iso::{IsoOptions, IsoStats, LodSelect, Method, active_bricks, lod_cut};
use brickvol_store::Store;

use crate::cli::{IsoArgs, IsoMethod};
use crate::output::Output;
use crate::{limits, outln};

pub fn run(args: &IsoArgs) -> Result<ExitCode> {
    if !args.iso.is_finite() {
        bail!(
            "--iso {}: give a finite isovalue in data units (an f32: within ±3.4e38)",
            args.iso
        );
    }
    limits::repeat("--repeat", args.repeat)?;
    let out = match &args.output {
        Some(path) => {
            // The path first (its own clearer refusals), then the format its name gives.
            let out = Output::from_store(path, "-o", &args.store)?;
            let format = brickvol_iso::write::MeshFormat::from_path(path, args.ascii)
                .with_context(|| format!("-o {}", path.display()))?;
            Some((out, format))
        }
        None => None,
    };
    if let Some(t) = args.tolerance
        && !(t.is_finite() && t >= 0.0)
    {
        bail!(
            "--tolerance {}: give an error in data units ≥ 0",
            limits::num(t)
        );
    }
    let cache_bytes = limits::mib("--cache", args.cache)?;
    if let Some(n) = args.threads {
        limits::threads("--threads", n)?;
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("cannot start the worker threads")?;
    }
    if let Some(r) = args.focus_radius
        && !(r.is_finite() && r > 0.0)
    {
        bail!(
            "--focus-radius {}: give a distance in world units > 0",
            limits::num(r)
        );
    }
    let mixed = (args.tolerance.is_some() && !args.single_level) || args.focus.is_some();
    if mixed && args.method != IsoMethod::Mc33 {
        bail!(
            "--method {}: mixed levels (--tolerance, --focus) are joined by mc33's transition \
             cells; use --method mc33, or --level L / --tolerance E --single-level for one level",
            match args.method {
                IsoMethod::McClassic => "mc-classic",
                _ => "tetra",
            }
        );
    }
    let store = super::open_store(&args.store, cache_bytes)?;
    let level = match (args.level, args.tolerance) {
        (Some(l), _) => {
            super::check_level(&store, &args.store, l).context("--level")?;
            l
        }
        (None, Some(t)) if args.single_level => level_for_tolerance(&store, args.iso, t),
        _ => 0,
    };
    let select = match (args.tolerance, args.focus) {
        _ if !mixed => None,
        (Some(t), _) => Some(LodSelect::Tolerance(t)),
        (None, Some(point)) => {
            let grid = store.layout().grid();
            let radius = args
                .focus_radius
                .unwrap_or(2.0 * store.layout().brick() as f64 * grid.spacing[0]);
            Some(LodSelect::Focus { point, radius })
        }
        (None, None) => None,
    };
    let cut = select.map(|s| lod_cut(&store, args.iso, s));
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
    // Timed runs before the last keep their mesh in memory (as a peer's would); the last one
    // streams to the output (a spool beside it, then the format), so a surface larger than
    // memory is never held whole; without -o it stays in memory.
    let bar = crate::progress::Bar::count("bricks");
    let progress = |done: u64, total: u64| bar.set(done, total);
    let mut runs = Vec::with_capacity(args.repeat);
    let extractor = brickvol_iso::Extractor::default();
    // One level through the extractor's pooled buffers, or the mixed-level cut.
    let extract = |sink: &mut dyn brickvol_iso::MeshSink,
                   progress: &(dyn Fn(u64, u64) + Sync)|
     -> Result<IsoStats> {
        match &cut {
            Some(cut) => extractor.isosurface_lod_into(&store, cut, &options, sink, progress),
            None => extractor.isosurface_into(&store, &options, sink, progress),
        }
        .with_context(|| extract_failed(args))
    };
    for _ in 1..args.repeat {
        let mut m = brickvol_iso::Mesh::default();
        let stats = extract(&mut m, &|_, _| {})?;
        runs.push(stats.seconds);
    }
    let mut mesh = None;
    let mut spooled = None;
    let stats = match &out {
        None => {
            let mut m = brickvol_iso::Mesh::default();
            let stats = extract(&mut m, &progress)?;
            mesh = Some(m);
            stats
        }
        Some((o, _)) => {
            let prefix = o.begin()?.with_extension("spool");
            let shown = o.path().display();
            let mut spool = brickvol_iso::Spool::create(&prefix).with_context(|| {
                format!(
                    "-o {shown}: cannot write the mesh's spool {}",
                    prefix.display()
                )
            })?;
            // A full disk shows while spooling: the error names the output it was for.
            let stats = extract(&mut spool, &progress)
                .with_context(|| format!("-o {shown}: cannot write the mesh"))?;
            spooled = Some(
                spool
                    .finish()
                    .with_context(|| format!("-o {shown}: cannot write the mesh"))?,
            );
            stats
        }
    };
    bar.finish();
    runs.push(stats.seconds);
    let warm: Vec<f64> = if runs.len() > 1 {
        runs[1..].to_vec()
    } else {
        runs.clone()
    };
    let median = median(&warm);

    let mut bytes_written = None;
    let t_write = std::time::Instant::now();
    if let (Some((out, format)), Some(src)) = (out, spooled.as_mut()) {
        let path = args.output.as_ref().expect("an output");
        out.write_with(|w| {
            brickvol_iso::write_source(src, format, w).map_err(std::io::Error::other)
        })?;
        bytes_written = std::fs::metadata(path).ok().map(|m| m.len());
    }
    let write_seconds = t_write.elapsed().as_secs_f64();
    // The topology needs every triangle (and 24 bytes more each to sort its edges): for a
    // streamed surface, up to TOPOLOGY_MAX triangles or with --topology, read back.
    let topo = match (&mesh, spooled.as_mut()) {
        (Some(m), _) => Some(m.topology()),
        (None, Some(s)) if stats.triangles <= TOPOLOGY_MAX || args.topology => {
            let t = s.all_triangles().context("cannot read the mesh back")?;
            Some(brickvol_iso::Topology::of(stats.vertices, &t))
        }
        _ => None,
    };
    drop(spooled);
    let cache = store.cache().stats();
    if args.json {
        let mut v = serde_json::to_value(&stats)?;
        let o = v.as_object_mut().expect("an object");
        o.insert("mixed".into(), serde_json::json!(cut.is_some()));
        o.insert("tolerance".into(), serde_json::json!(args.tolerance));
        o.insert("runs".into(), serde_json::json!(runs));
        o.insert("median_seconds".into(), serde_json::json!(median));
        o.insert(
            "threads".into(),
            serde_json::json!(rayon::current_num_threads()),
        );
        o.insert("topology".into(), serde_json::to_value(topo)?);
        o.insert("euler".into(), serde_json::json!(topo.map(|t| t.euler)));
        o.insert(
            "closed".into(),
            serde_json::json!(topo.map(|t| t.is_closed_manifold())),
        );
        o.insert(
            "edge_manifold".into(),
            serde_json::json!(topo.map(|t| t.non_manifold_edges == 0)),
        );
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
        // Now, at the end: anonymous memory (what the budget bounds) apart from the store's
        // mapped file pages (page cache, reclaimable).
        o.insert(
            "rss_anon_bytes".into(),
            serde_json::json!(super::build::proc_status("RssAnon:")),
        );
        o.insert(
            "rss_file_bytes".into(),
            serde_json::json!(super::build::proc_status("RssFile:")),
        );
        o.insert("cache_budget_bytes".into(), serde_json::json!(cache_bytes));
        o.insert(
            "output".into(),
            serde_json::json!(args.output.as_ref().map(|p| p.display().to_string())),
        );
        outln!("{}", serde_json::to_string(&v)?);
    } else {
        print_summary(args, &stats, median, topo.as_ref(), bytes_written);
    }
    Ok(ExitCode::SUCCESS)
}

/// The most triangles of a streamed surface whose topology is checked without --topology (the
/// check reads the triangles back and sorts their edges: 36 bytes a triangle, beyond the cache).
const TOPOLOGY_MAX: usize = 2_000_000;

fn extract_failed(args: &IsoArgs) -> String {
    format!("cannot extract the isosurface of {}", args.store.display())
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
    topo: Option<&brickvol_iso::Topology>,
    bytes: Option<u64>,
) {
    let level = if s.lod_leaves.is_empty() {
        format!("level {}", s.level)
    } else {
        let per: Vec<String> = s
            .bricks_by_level()
            .map(|(l, n)| format!("{n} at {l}"))
            .collect();
        format!("mixed levels, bricks {}", per.join(", "))
    };
    outln!(
        "{} at {} ({level}, {}): {} triangles, {} vertices in {:.3} s{}",
        args.store.display(),
        limits::num(s.iso),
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
    outln!(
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
    outln!(
        "  phases: cut {:.3} s, extract {:.3} s, merge {:.3} s",
        s.phases.cut,
        s.phases.extract,
        s.phases.merge
    );
    let shape = match topo {
        _ if s.triangles == 0 => "empty: the isovalue crosses no cell of the volume".to_string(),
        Some(t) if t.is_closed_manifold() => format!("closed, Euler characteristic {}", t.euler),
        Some(t) => format!(
            "open: {} boundary edges, {} non-manifold",
            t.boundary_edges, t.non_manifold_edges
        ),
        None => format!(
            "topology not checked above {TOPOLOGY_MAX} triangles written to a file (--topology checks it)"
        ),
    };
    outln!(
        "  surface: {shape}; area {:.6e}, enclosed volume {:.6e} (world units)",
        s.area,
        s.volume
    );
    if let (Some(p), Some(b)) = (&args.output, bytes) {
        outln!("  wrote {} ({:.1} MB)", p.display(), b as f64 / 1e6);
    }
}
