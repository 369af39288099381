//! `brickvol info`: a store's manifest, level table and histogram, its per-brick histogram table,
//! and on request one brick's record and histogram, as text or JSON.

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Result, bail};
use brickvol_store::{BrickKey, Store, StoreOptions};

use crate::outln;

pub fn run(path: &Path, json: bool, brick: Option<[u32; 4]>) -> Result<ExitCode> {
    let store = super::open_store(path, StoreOptions::default().cache_bytes)?;
    let m = store.manifest();
    let voxels = m.dims.iter().map(|&d| d as u64).product::<u64>();
    let key = brick.map(|[l, x, y, z]| BrickKey::new(l, [x, y, z]));
    if let Some(k) = key
        && !store.layout().contains(k)
    {
        match store.layout().level(k.level as usize) {
            Some(s) => bail!(
                "{k} does not exist: level {} has {}×{}×{} bricks",
                k.level,
                s.bricks[0],
                s.bricks[1],
                s.bricks[2]
            ),
            None => bail!(
                "level {} does not exist; this store has levels 0..={}",
                k.level,
                store.level_count() - 1
            ),
        }
    }
    let tables = store.brick_histograms().map(|h| {
        serde_json::json!({
            "file": brickvol_store::format::HIST_FILE,
            "bins": h.bins(),
            "range": h.range(),
        })
    });
    if json {
        let v = serde_json::json!({
            "path": path,
            "dims": m.dims,
            "spacing": m.spacing,
            "origin": m.origin,
            "orientation": m.orientation,
            "type": m.scalar,
            "source_type": m.source_type,
            "levels": m.levels.len(),
            "level_table": m.levels,
            "value_range": m.value_range,
            "nan_voxels": m.nan_voxels,
            "inf_voxels": m.inf_voxels,
            "finite_voxels": voxels.saturating_sub(m.nan_voxels + m.inf_voxels),
            "brick": m.brick,
            "apron": m.apron,
            "filter": m.filter,
            "codec": m.codec,
            "shuffle": m.shuffle,
            "histogram": m.histogram,
            "index_bytes": m.index.bytes,
            "data_bytes": m.data.bytes,
            "format_version": format!("{}.{}", m.format_major, m.format_minor),
            "tool_version": m.tool_version,
            "source": m.source,
            "brick_histograms": tables,
            "selected_brick": key.map(|k| brick_json(&store, k)),
        });
        outln!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(ExitCode::SUCCESS);
    }
    outln!("store      {}", path.display());
    outln!("source     {} ({})", m.source, m.source_type);
    outln!(
        "dims       {} × {} × {} {}",
        m.dims[0],
        m.dims[1],
        m.dims[2],
        m.scalar
    );
    outln!("spacing    {:?}   origin {:?}", m.spacing, m.origin);
    match m.orientation {
        Some(o) => {
            let [x, y, z] = o.directions().map(|d| format!("{d:?}").to_lowercase());
            outln!("orientation {o} (+x {x}, +y {y}, +z {z})");
        }
        None => outln!(
            "orientation unknown: views take the axes as LPS (rebuild with --orientation to set it)"
        ),
    }
    match m.value_range {
        Some([a, b]) => outln!(
            "range      [{a}, {b}]   NaN voxels {}   Inf voxels {}",
            m.nan_voxels,
            m.inf_voxels
        ),
        // No finite value: say what the voxels are (NaN, ±Inf or both), not "all NaN".
        None => outln!(
            "range      no finite value   NaN voxels {}   Inf voxels {}{}",
            m.nan_voxels,
            m.inf_voxels,
            if m.nan_voxels == voxels {
                "   (every voxel is NaN)"
            } else if m.inf_voxels == voxels {
                "   (every voxel is ±Inf)"
            } else {
                ""
            }
        ),
    }
    outln!(
        "bricks     {}³ + apron {} ({}³ payloads, {:.1}% overhead), {} {}, filter {:?}",
        m.brick,
        m.apron,
        m.payload_edge(),
        ((m.payload_edge() as f64 / m.brick as f64).powi(3) - 1.0) * 100.0,
        m.codec,
        if m.shuffle { "+ byte shuffle" } else { "" },
        m.filter
    );
    outln!(
        "files      index {:.2} MB, data {:.2} MB, format {}.{}",
        m.index.bytes as f64 / 1e6,
        m.data.bytes as f64 / 1e6,
        m.format_major,
        m.format_minor
    );
    match store.brick_histograms() {
        Some(h) => outln!(
            "histograms {} bins per brick over [{}, {}] ({})",
            h.bins(),
            h.range()[0],
            h.range()[1],
            brickvol_store::format::HIST_FILE
        ),
        None => outln!("histograms none (a format 1.0 store)"),
    }
    outln!("\nlevel  dims                 bricks          uniform   payload MB  error bound");
    for l in &m.levels {
        outln!(
            "{:>5}  {:>5}×{:>5}×{:>5}  {:>4}×{:>3}×{:>3}={:<6} {:>7}  {:>10.2}  {:>11.4}{}",
            l.level,
            l.dims[0],
            l.dims[1],
            l.dims[2],
            l.bricks[0],
            l.bricks[1],
            l.bricks[2],
            l.records,
            l.uniform_bricks,
            l.payload_bytes as f64 / 1e6,
            l.error_max,
            if l.unbounded_bricks > 0 {
                format!(" ({} unbounded: ±Inf)", l.unbounded_bricks)
            } else {
                String::new()
            }
        );
    }
    let h = &m.histogram;
    let peak = h.counts.iter().copied().max().unwrap_or(0).max(1);
    outln!(
        "\nhistogram of level 0 (32 of 256 bins merged per row, log scale){}",
        if h.exact { "" } else { ", approximate (f32)" }
    );
    let width = (h.max - h.min) / 32.0;
    for row in 0..32 {
        let c: u64 = h.counts[row * 8..row * 8 + 8].iter().sum();
        let bar = if c == 0 {
            0
        } else {
            (((c as f64).ln() + 1.0) / ((peak as f64 * 8.0).ln() + 1.0) * 50.0).round() as usize
        };
        outln!(
            "{:>12.1}  {:<50} {}",
            h.min + row as f64 * width,
            "#".repeat(bar),
            c
        );
    }
    if let Some(k) = key {
        print_brick(&store, k);
    }
    Ok(ExitCode::SUCCESS)
}

fn brick_json(store: &Store, k: BrickKey) -> serde_json::Value {
    let r = store.record(k).expect("checked");
    let lay = store.layout();
    let core = lay.core(k);
    let f = lay.footprint(k.level as usize, core);
    serde_json::json!({
        "level": k.level,
        "coord": k.coord,
        "core": [core.lo, core.hi],
        "footprint": [f.lo, f.hi],
        "min": r.min,
        "max": r.max,
        "error_max": r.error_max,
        "error_rms": r.error_rms,
        "flags": {
            "uniform": r.is_uniform(),
            "all_nan": r.is_all_nan(),
            "has_nan": r.has_nan(),
            "has_inf": r.has_inf(),
        },
        "payload_bytes": r.length,
        "histogram": store.histogram(k),
    })
}

fn print_brick(store: &Store, k: BrickKey) {
    let r = store.record(k).expect("checked");
    let lay = store.layout();
    let core = lay.core(k);
    let f = lay.footprint(k.level as usize, core);
    outln!(
        "\n{k}: core {:?}..{:?} (level-0 voxels {:?}..{:?})",
        core.lo,
        core.hi,
        f.lo,
        f.hi
    );
    outln!(
        "  footprint range [{}, {}], error bound {}, RMS {}, {}{}{}{}",
        r.min,
        r.max,
        r.error_max,
        r.error_rms,
        if r.is_uniform() {
            format!("uniform (value {})", r.uniform_value)
        } else {
            format!("payload {} bytes", r.length)
        },
        if r.is_all_nan() { ", all NaN" } else { "" },
        if r.has_nan() && !r.is_all_nan() {
            ", holds NaN"
        } else {
            ""
        },
        if r.has_inf() { ", holds ±Inf" } else { "" },
    );
    let (Some(h), Some(t)) = (store.histogram(k), store.brick_histograms()) else {
        outln!("  no histogram (a format 1.0 store)");
        return;
    };
    let peak = h.iter().copied().fold(0f32, f32::max).max(1.0);
    outln!(
        "  histogram of its level-0 voxels ({} bins, linear scale, empty bins left out)",
        h.len()
    );
    for (j, &c) in h.iter().enumerate() {
        if c == 0.0 {
            continue;
        }
        let (a, b) = t.bin_edges(j);
        let bar = ((c / peak) * 50.0).ceil() as usize;
        outln!("  {a:>12.1} .. {b:<12.1} {:<50} {c}", "#".repeat(bar));
    }
}
