//! `brickvol demo`: generate a CT phantom, build its store, print info, write slices, render,
//! extract the bone surface (level 0, and mixed levels joined without cracks), verify.

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, Result};
use brickvol_store::{BuildOptions, Store, verify};

use crate::cli::Axis;
use crate::outln;

pub fn run(out: &Path, dims: [usize; 3]) -> Result<ExitCode> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let input = out.join("ct-phantom.nrrd");
    eprintln!(
        "1/6 generating a CT phantom {}×{}×{} i16 → {}",
        dims[0],
        dims[1],
        dims[2],
        input.display()
    );
    // The demo folder is the demo's own: a rerun replaces its phantom.
    super::generate::gen_file("ct-phantom", Some(dims), 0, &input, true)?;
    let store = out.join("ct-phantom.bvol");
    eprintln!("2/6 building {}", store.display());
    let mut reader = brickvol_volume::open(&input, &Default::default())
        .with_context(|| format!("cannot read {}", input.display()))?;
    // The library's defaults, replacing the store of an earlier demo.
    let opts = BuildOptions {
        overwrite: true,
        ..BuildOptions::default()
    };
    super::build::build_store(reader.as_mut(), &store, &opts, false)?;
    eprintln!("3/6 info");
    super::info::run(&store, false, None)?;
    eprintln!("4/6 slices");
    let slice = super::slice::slice_png;
    for (axis, name) in [(Axis::Z, "slice-z.png"), (Axis::Y, "slice-y.png")] {
        slice(&store, axis, None, 0, Some((40.0, 400.0)), &out.join(name))?;
    }
    // Level 2, or the coarsest level when a small phantom has fewer.
    let coarse = Store::open(&store)?.level_count().min(3) - 1;
    slice(
        &store,
        Axis::Y,
        None,
        coarse,
        Some((40.0, 400.0)),
        &out.join(format!("slice-y-level{coarse}.png")),
    )?;
    eprintln!("5/6 render");
    super::render::run(&crate::cli::RenderArgs {
        store: Some(store.clone()),
        output: Some(out.join("render-bone.png")),
        preset: Some("ct-bone".into()),
        size: Some((256, 256)),
        azimuth: Some(30.0),
        elevation: Some(10.0),
        cache: 1024,
        frames: 1,
        ..Default::default()
    })?;
    eprintln!("6/6 isosurfaces: level 0, and mixed levels (level 0 at the top of the head)");
    let bone = crate::cli::IsoArgs {
        store: store.clone(),
        iso: 400.0,
        output: Some(out.join("bone.ply")),
        level: None,
        tolerance: None,
        method: crate::cli::IsoMethod::Mc33,
        cache: 512,
        ascii: false,
        no_normals: false,
        json: false,
        repeat: 1,
        threads: None,
        topology: false,
        single_level: false,
        focus: None,
        focus_radius: None,
    };
    super::iso::run(&bone)?;
    // Mixed levels, as a viewer would ask: level 0 near the top of the head, coarser bricks away
    // from it, joined without cracks.
    let focus = {
        let g = *Store::open(&store)?.layout().grid();
        // Slice 0 is above the head.
        g.world([g.dims[0] as f64 / 2.0, g.dims[1] as f64 / 2.0, 0.0])
    };
    super::iso::run(&crate::cli::IsoArgs {
        output: Some(out.join("bone-mixed.ply")),
        focus: Some(focus),
        ..bone
    })?;
    let report = verify(&store, 1, &|_, _| {});
    outln!(
        "verify: {} bricks, {} problem(s)",
        report.bricks,
        report.problems.len()
    );
    outln!("demo done: see {}", out.display());
    Ok(if report.ok() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
