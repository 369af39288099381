//! `brickvol info`: a store's manifest, level table and histogram, as text or JSON.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Result;
use brickvol_store::StoreOptions;

use crate::outln;

pub fn run(path: &Path, json: bool) -> Result<ExitCode> {
    let store = super::open_store(path, StoreOptions::default().cache_bytes)?;
    let m = store.manifest();
    let voxels = m.dims.iter().map(|&d| d as u64).product::<u64>();
    if json {
        let v = serde_json::json!({
            "path": path,
            "dims": m.dims,
            "spacing": m.spacing,
            "origin": m.origin,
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
    Ok(ExitCode::SUCCESS)
}
