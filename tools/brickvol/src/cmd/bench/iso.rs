//! `brickvol bench iso`: isosurface extraction from a warm store against a brute-force full scan
//! of our own (every brick decoded, every cell classified: the same mesh), per method, and per
//! level with the sampled Hausdorff distance and area error against level 0; then time against
//! the fraction of active bricks over a sweep of isovalues. Tables (markdown, CSV) and SVG
//! plots headed by the machine.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use brickvol_benches::report::{Align, Header, Point, Report, Scatter, Table};
use brickvol_iso::{IsoOptions, IsoStats, LodSelect, Mesh, Method, hausdorff, lod_cut};
use brickvol_store::Store;

use super::{median, min_max};

/// What `bench iso` is asked.
pub struct IsoBench {
    pub dataset: String,
    pub dims: Option<[usize; 3]>,
    pub store: Option<PathBuf>,
    pub isos: Vec<f32>,
    pub out: PathBuf,
    pub runs: usize,
    /// The `--cache` budget in bytes, checked ([`super::cache_bytes`]).
    pub cache_bytes: u64,
    pub sweep: usize,
}

fn ensure_store(b: &IsoBench) -> Result<PathBuf> {
    super::ensure_store(b.store.as_deref(), &b.dataset, b.dims, &b.out, "iso")
}

/// A warm run (the first, which decodes, is left out) and `runs` timed ones: of one level, or
/// (with `select`) of mixed levels, the cut's selection and balancing timed with it.
fn timed(
    store: &Store,
    o: &IsoOptions,
    select: Option<LodSelect>,
    runs: usize,
) -> Result<(Vec<f64>, Mesh, IsoStats)> {
    let extractor = brickvol_iso::Extractor::default();
    let once = || -> Result<(Mesh, IsoStats, f64)> {
        match select {
            None => {
                let (m, s) = extractor.isosurface(store, o)?;
                let t = s.seconds;
                Ok((m, s, t))
            }
            Some(sel) => {
                let t0 = std::time::Instant::now();
                let cut = lod_cut(store, o.iso, sel);
                let mut m = Mesh::default();
                let s = extractor.isosurface_lod_into(store, &cut, o, &mut m, &|_, _| {})?;
                Ok((m, s, t0.elapsed().as_secs_f64()))
            }
        }
    };
    once()?;
    let mut secs = Vec::with_capacity(runs);
    let mut last = None;
    for _ in 0..runs {
        let (m, s, t) = once()?;
        secs.push(t);
        last = Some((m, s));
    }
    let (m, s) = last.expect("runs ≥ 1");
    Ok((secs, m, s))
}

/// Tolerances that mix levels on this store at `iso`: per level ≥ 1, the median bound of the
/// bricks the surface crosses there.
fn tolerances(store: &Store, iso: f32) -> Vec<f64> {
    let mut t: Vec<f64> = (1..store.level_count())
        .filter_map(|l| {
            let (bricks, _) = brickvol_iso::active_bricks(store, l, iso);
            let mut e: Vec<f64> = bricks
                .iter()
                .filter_map(|&k| store.record(k))
                .map(|r| f64::from(r.error_max))
                .filter(|e| e.is_finite())
                .collect();
            e.sort_by(f64::total_cmp);
            e.get(e.len() / 2).copied()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t.dedup();
    t
}

pub fn run(b: &IsoBench) -> Result<ExitCode> {
    let path = ensure_store(b)?;
    let store = crate::cmd::open_store(&path, b.cache_bytes)?;
    let range = store.manifest().value_range.unwrap_or([0.0, 1.0]);
    let isos = if !b.isos.is_empty() {
        b.isos.clone()
    } else if b.dataset == "marschner-lobb" && b.store.is_none() {
        vec![0.5]
    } else if b.dataset.starts_with("ct-phantom") && b.store.is_none() {
        vec![400.0, -500.0]
    } else {
        vec![((range[0] + range[1]) * 0.5) as f32]
    };
    let dims = store.level(0)?.dims;
    let voxels = dims.iter().map(|&d| d as f64).product::<f64>();
    let name = super::store_name(&path);
    let threads = rayon::current_num_threads();
    let spacing0 = store.layout().grid().spacing;
    let voxel = spacing0.iter().copied().fold(f64::INFINITY, f64::min);

    let mut table = Table::new(&[
        ("iso", Align::Right),
        ("configuration", Align::Left),
        ("median s", Align::Right),
        ("min–max s", Align::Right),
        ("Mvoxels/s", Align::Right),
        ("Mtriangles/s", Align::Right),
        ("triangles", Align::Right),
        ("bricks visited", Align::Right),
        ("cells classified", Align::Right),
        ("Hausdorff (voxels)", Align::Right),
        ("mean distance (voxels)", Align::Right),
        ("area error", Align::Right),
        ("index bound", Align::Right),
    ]);
    let mut plot = Scatter::new(
        "median seconds",
        "Hausdorff distance to level 0 (level-0 voxels)",
        "Isosurfaces: time against geometric error",
    );
    let mut notes = String::new();
    for &iso in &isos {
        let base = IsoOptions {
            iso,
            ..Default::default()
        };
        let mut configs: Vec<(String, IsoOptions)> = vec![
            (
                "full scan (no culling), mc33".into(),
                IsoOptions {
                    cull: false,
                    ..base
                },
            ),
            ("culled, mc33".into(), base),
            (
                "culled, mc33, no normals".into(),
                IsoOptions {
                    normals: false,
                    ..base
                },
            ),
            (
                "culled, mc-classic".into(),
                IsoOptions {
                    method: Method::McClassic,
                    ..base
                },
            ),
            (
                "culled, tetra".into(),
                IsoOptions {
                    method: Method::Tetra,
                    ..base
                },
            ),
        ];
        for l in 1..store.level_count() {
            configs.push((
                format!("culled, mc33, level {l}"),
                IsoOptions { level: l, ..base },
            ));
        }
        let mut configs: Vec<(String, IsoOptions, Option<LodSelect>)> =
            configs.into_iter().map(|(l, o)| (l, o, None)).collect();
        // Mixed levels, joined without cracks: by tolerance, and refined near a point on the
        // surface (the centre of its first level-0 brick; level 0 within one brick of it).
        for t in tolerances(&store, iso) {
            configs.push((
                format!("mixed, tolerance {t:.4}"),
                base,
                Some(LodSelect::Tolerance(t)),
            ));
        }
        let layout = store.layout();
        if let Some(&first) = brickvol_iso::active_bricks(&store, 0, iso).0.first() {
            let b = layout.brick() as f64;
            let g = *layout.grid();
            let centre = g.world(first.coord.map(|c| (f64::from(c) + 0.5) * b));
            configs.push((
                "mixed, focus on the surface".into(),
                base,
                Some(LodSelect::Focus {
                    point: centre,
                    radius: b * g.spacing[0],
                }),
            ));
        }
        let mut reference: Option<Mesh> = None;
        let mut full_median = None;
        for (label, o, select) in &configs {
            eprintln!("iso {iso}: {label} …");
            let (mut secs, mesh, stats) = timed(&store, o, *select, b.runs)?;
            let mixed = select.is_some();
            let (lo, hi) = min_max(&secs);
            let med = median(&mut secs);
            if label.starts_with("full scan") {
                full_median = Some(med);
            }
            // Against the level-0 mesh; unknown ("—") where either mesh is empty: no surface
            // at this isovalue has no distance to it and no relative area error.
            let (hd, mean, area_err) = match (&reference, o.level) {
                (Some(r), l)
                    if (l > 0 || mixed)
                        && !mesh.triangles.is_empty()
                        && !r.triangles.is_empty() =>
                {
                    let h = hausdorff(&mesh, r);
                    (
                        Some(h.max / voxel),
                        Some(h.mean / voxel),
                        Some((mesh.area() - r.area()) / r.area()),
                    )
                }
                _ => (None, None, None),
            };
            let (hd, mean, area_err) = (
                hd.filter(|v| v.is_finite()),
                mean.filter(|v| v.is_finite()),
                area_err.filter(|v| v.is_finite()),
            );
            let bound = if let Some(LodSelect::Tolerance(t)) = select {
                Some(*t as f32)
            } else {
                (o.level > 0 && !mixed).then(|| {
                    let (bricks, _) = brickvol_iso::active_bricks(&store, o.level, iso);
                    bricks
                        .iter()
                        .filter_map(|&k| store.record(k))
                        .map(|r| r.error_max)
                        .fold(0.0f32, f32::max)
                })
            };
            let label = if mixed {
                let per: Vec<String> = stats
                    .bricks_by_level()
                    .map(|(l, n)| format!("{n}@{l}"))
                    .collect();
                format!("{label} (bricks {})", per.join(" "))
            } else {
                label.clone()
            };
            if let (Some(h), true) = (hd, o.level > 0 || mixed) {
                let name = match select {
                    Some(LodSelect::Tolerance(t)) => format!("{iso}: tolerance {t:.3}"),
                    Some(_) => format!("{iso}: focus"),
                    None => format!("{iso}: level {}", o.level),
                };
                plot.points.push(Point::new(name, med, h));
            } else if label == "culled, mc33" && !mesh.triangles.is_empty() {
                plot.points
                    .push(Point::new(format!("{iso}: level 0"), med, 0.0));
            }
            table.row([
                format!("{iso}"),
                label.clone(),
                format!("{med:.4}"),
                format!("{lo:.4}–{hi:.4}"),
                format!("{:.0}", voxels / med / 1e6),
                format!("{:.2}", stats.triangles as f64 / med / 1e6),
                stats.triangles.to_string(),
                format!("{}/{}", stats.bricks_visited, stats.bricks_total),
                stats.cells.cells_classified.to_string(),
                hd.map_or("—".into(), |h| format!("{h:.3}")),
                mean.map_or("—".into(), |h| format!("{h:.3}")),
                area_err.map_or("—".into(), |e| format!("{:+.3}%", e * 100.0)),
                bound.map_or("—".into(), |v| format!("{v:.4}")),
            ]);
            if o.level == 0 && o.method == Method::Mc33 && o.normals && o.cull && !mixed {
                if let Some(f) = full_median {
                    notes.push_str(&format!(
                        "- iso {iso}: culling is {:.1}× the full scan ({} of {} bricks visited, {:.1}% of the cells classified).\n",
                        f / med,
                        stats.bricks_visited,
                        stats.bricks_total,
                        100.0 * stats.cells.cells_classified as f64 / stats.level_voxels.max(1) as f64
                    ));
                }
                if mesh.triangles.is_empty() {
                    notes.push_str(&format!(
                        "- iso {iso}: no surface at this isovalue (an empty mesh): its distances and area errors are unknown (—).\n"
                    ));
                }
                reference = Some(mesh);
            }
        }
    }
    notes.push_str(&format!(
        "- {threads} threads; warm cache (each configuration's first run, which decodes, is not timed); Mvoxels/s counts every voxel of level 0 (what a full scan must look at).\n\
         - Hausdorff: sampled at every vertex of both meshes (the largest, and the mean, of the distances from each mesh's vertices to the other mesh), in level-0 voxels ({voxel} world units); area error against the level-0 mesh; index bound: the largest error_max of the bricks the level's surface crosses (data units).\n"
    ));
    let mut rep = Report::new("Isosurfaces: speed against error", Header::now(), table);
    rep.intro = format!(
        "Store {} ({}×{}×{} {}), {} runs each, median.",
        path.display(),
        dims[0],
        dims[1],
        dims[2],
        store.scalar().name(),
        b.runs
    );
    rep.notes = notes;
    rep.plot = Some(plot);
    let written = rep.write(&b.out, &format!("iso-{name}"))?;
    print!("{}", rep.markdown());
    eprintln!("{}", written.describe());

    if b.sweep > 0 {
        sweep(b, &store, &name, range)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Time against the fraction of active bricks, over isovalues spread across the value range.
fn sweep(b: &IsoBench, store: &Store, name: &str, range: [f64; 2]) -> Result<()> {
    let mut table = Table::new(&[
        ("iso", Align::Right),
        ("active bricks", Align::Right),
        ("fraction", Align::Right),
        ("median s", Align::Right),
        ("ms per active brick", Align::Right),
        ("triangles", Align::Right),
    ]);
    let mut plot = Scatter::new(
        "fraction of active bricks",
        "median seconds",
        "Isosurfaces: time against the active bricks",
    );
    let n = b.sweep;
    for k in 0..n {
        // Quantiles of the value range, skewed towards both ends where few bricks are active.
        let f = (k as f64 + 0.5) / n as f64;
        let iso = (range[0] + (range[1] - range[0]) * f) as f32;
        let o = IsoOptions {
            iso,
            ..Default::default()
        };
        let (mut secs, _, s) = timed(store, &o, None, b.runs)?;
        let med = median(&mut secs);
        let frac = s.bricks_visited as f64 / s.bricks_total.max(1) as f64;
        plot.points.push(Point::new(format!("{iso}"), frac, med));
        table.row([
            format!("{iso}"),
            format!("{}/{}", s.bricks_visited, s.bricks_total),
            format!("{:.1}%", frac * 100.0),
            format!("{med:.4}"),
            if s.bricks_visited > 0 {
                format!("{:.3}", med * 1e3 / s.bricks_visited as f64)
            } else {
                "—".into()
            },
            s.triangles.to_string(),
        ]);
    }
    let mut rep = Report::new(
        "Isosurfaces: time against the fraction of active bricks",
        Header::now(),
        table,
    );
    rep.intro = "Isovalues spread over the value range; warm cache; median of the runs.".into();
    rep.plot = Some(plot);
    let written = rep.write(&b.out, &format!("iso-sweep-{name}"))?;
    print!("{}", rep.markdown());
    eprintln!("{}", written.describe());
    Ok(())
}
