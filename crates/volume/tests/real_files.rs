//! Real files against an independent reader: every volume that `scripts/fetch-real-data.sh` put
//! under `data/real/` is read with brickvol and compared with what nibabel (NIfTI), pynrrd (NRRD
//! written by pynrrd) and VTK (legacy files written by VTK) saw when they read the same file:
//! the type in the file (`reader_dtype`) and the type brickvol stores, shape, spacing, origin,
//! sum, min, max, NaN count and values at fixed indices. Files brickvol must refuse (4D series,
//! NIfTI-2) must fail with the expected message. The second test writes volumes with brickvol's
//! writers and has VTK and pynrrd read them back (type, geometry and values).
//!
//! Both tests need the data, so they are ignored by a plain `cargo test` (which lists them as
//! ignored) and fail loudly when run without it:
//!
//! ```text
//! scripts/fetch-real-data.sh && cargo test -p brickvol-volume --test real_files -- --ignored --nocapture
//! ```

use std::path::{Path, PathBuf};

use brickvol_volume::{OpenOptions, Scalar, open, with_scalar};
use serde_json::Value;

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/real")
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    a == b || (a - b).abs() <= rel * a.abs().max(b.abs()).max(1.0)
}

/// A number from expected.json: null is NaN, "inf"/"-inf" are infinities.
fn f(v: &Value) -> f64 {
    match v.as_str() {
        Some("inf") => f64::INFINITY,
        Some("-inf") => f64::NEG_INFINITY,
        _ => v.as_f64().unwrap_or(f64::NAN),
    }
}

/// Reads `path` slice by slice and compares it with `e`; returns what differs.
fn check_volume(path: &Path, e: &Value) -> Result<String, String> {
    let mut r = open(path, &OpenOptions::default()).map_err(|err| format!("open failed: {err}"))?;
    let info = r.info().clone();
    let mut problems = Vec::new();
    // Relative tolerance: f32 rounding of scaled data, or fewer digits in text files.
    let tol = e["tolerance"].as_f64().unwrap_or(1e-6);
    let shape: Vec<usize> = e["shape"]
        .as_array()
        .map(|a| a.iter().map(|v| v.as_u64().unwrap_or(0) as usize).collect())
        .unwrap_or_default();
    if info.grid.dims.to_vec() != shape {
        return Err(format!("dims {:?}, nibabel {shape:?}", info.grid.dims));
    }
    // The type in the file, as the independent reader saw it, and the type brickvol stores
    // (scaled NIfTI data is f32; u8, u16, i16 stay; i8 widens to i16; the rest becomes f32).
    let reader = e["reader"].as_str().unwrap_or("?");
    match e["reader_dtype"].as_str() {
        Some(t) if t == info.source_type.name() => {}
        Some(t) => problems.push(format!(
            "file type {} vs {t} as {reader} reads it",
            info.source_type.name()
        )),
        None => problems.push("expected.json has no reader_dtype: re-run the script".into()),
    }
    if info.scalar.name() != e["dtype"].as_str().unwrap_or("") {
        problems.push(format!(
            "stored type {} vs {}",
            info.scalar.name(),
            e["dtype"]
        ));
    }
    if e["scaled"].as_bool() == Some(true) && info.scalar.name() != "f32" {
        problems.push(format!("{reader} scales the data but brickvol does not"));
    }
    for a in 0..3 {
        let (s, o) = (f(&e["spacing"][a]), f(&e["origin"][a]));
        if !close(info.grid.spacing[a], s, 1e-6) {
            problems.push(format!("spacing[{a}] {} vs {s}", info.grid.spacing[a]));
        }
        if !close(info.grid.origin[a], o, 1e-6) {
            problems.push(format!("origin[{a}] {} vs {o}", info.grid.origin[a]));
        }
    }
    // Samples by slice, so the volume is streamed once, front to back.
    let mut samples: Vec<(usize, usize, usize, f64)> = e["samples"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|s| {
                    let i = |k: usize| s[k].as_u64().unwrap_or(0) as usize;
                    (i(0), i(1), i(2), f(&s[3]))
                })
                .collect()
        })
        .unwrap_or_default();
    samples.sort_by_key(|s| s.2);
    let (nx, nz) = (info.grid.dims[0], info.grid.dims[2]);
    let mut slice = vec![0u8; info.slice_bytes()];
    let (mut sum, mut min, mut max, mut nans) = (0.0f64, f64::INFINITY, f64::NEG_INFINITY, 0u64);
    let mut next_sample = 0;
    let mut bad_samples = 0;
    for z in 0..nz {
        r.read_slices(z, &mut slice)
            .map_err(|err| format!("slice {z}: {err}"))?;
        let values: Vec<f64> = with_scalar!(info.scalar, T => {
            bytemuck::cast_slice::<u8, T>(&slice).iter().map(|v| v.to_f64()).collect()
        });
        for &v in &values {
            if v.is_nan() {
                nans += 1;
            } else if v.is_finite() {
                sum += v;
                min = min.min(v);
                max = max.max(v);
            }
        }
        while next_sample < samples.len() && samples[next_sample].2 == z {
            let (i, j, k, want) = samples[next_sample];
            let got = values[j * nx + i];
            if !(close(got, want, tol) || (got.is_nan() && want.is_nan())) {
                bad_samples += 1;
                if bad_samples <= 3 {
                    problems.push(format!("value at ({i},{j},{k}) {got} vs {want}"));
                }
            }
            next_sample += 1;
        }
    }
    let abs_sum = f(&e["abs_sum"]);
    if (sum - f(&e["sum"])).abs() > tol * abs_sum.max(1.0) {
        problems.push(format!("sum {sum} vs {}", e["sum"]));
    }
    if !e["min"].is_null() && (!close(min, f(&e["min"]), tol) || !close(max, f(&e["max"]), tol)) {
        problems.push(format!(
            "range [{min}, {max}] vs [{}, {}]",
            e["min"], e["max"]
        ));
    }
    if nans != e["nan_count"].as_u64().unwrap_or(0) {
        problems.push(format!("{nans} NaN vs {}", e["nan_count"]));
    }
    if bad_samples > 0 {
        problems.push(format!("{bad_samples} of {} samples differ", samples.len()));
    }
    if problems.is_empty() {
        Ok(format!(
            "{:?} {} (file {}, as {reader} reads it) sum {sum:.6e} range [{min}, {max}], {} \
             samples equal",
            info.grid.dims,
            info.scalar.name(),
            info.source_type.name(),
            samples.len()
        ))
    } else {
        Err(problems.join("; "))
    }
}

/// Why a real-file test cannot run, as a panic that says what to do.
fn missing(what: &str) -> ! {
    panic!(
        "{what}; run `scripts/fetch-real-data.sh` (needs python3 and PyPI), then `cargo test -p \
         brickvol-volume --test real_files -- --ignored`"
    )
}

#[test]
#[ignore = "needs data/real: run scripts/fetch-real-data.sh"]
fn real_files_match_nibabel_pynrrd_and_vtk() {
    let dir = data_dir();
    let expected = dir.join("expected.json");
    if !expected.exists() {
        missing(&format!("{} not found", expected.display()));
    }
    let text = std::fs::read_to_string(&expected).unwrap();
    let doc: Value = serde_json::from_str(&text).unwrap();
    let files = doc["files"].as_array().expect("expected.json lists files");
    assert!(!files.is_empty(), "expected.json lists no files");
    // Every reader the script uses must have contributed, or part of the comparison is missing.
    for reader in ["nibabel", "pynrrd", "vtk"] {
        if !files.iter().any(|e| e["reader"] == reader) {
            missing(&format!("expected.json has no file read by {reader}"));
        }
    }
    println!("reference: {}", doc["generator"]);
    let mut failures = Vec::new();
    let mut passed = 0;
    for e in files {
        let rel = e["path"].as_str().unwrap_or("?");
        let path = dir.join(rel);
        let outcome = if let Some(want) = e["expect_error"].as_str() {
            match open(&path, &OpenOptions::default()) {
                Ok(_) => Err(format!("opened, but brickvol must refuse it ({want})")),
                Err(err) if err.to_string().contains(want) => Ok(format!("refused: {err}")),
                Err(err) => Err(format!("refused without '{want}': {err}")),
            }
        } else {
            check_volume(&path, e)
        };
        match outcome {
            Ok(msg) => {
                passed += 1;
                println!("ok   {rel}: {msg}");
            }
            Err(msg) => {
                println!("FAIL {rel}: {msg}");
                failures.push(format!("{rel}: {msg}"));
            }
        }
    }
    println!("{passed} of {} real files as expected", files.len());
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Reads the files named on the command line with VTK's `vtkStructuredPointsReader` (the reader
/// ParaView uses for legacy files) or pynrrd, and prints what it saw as JSON.
const READ_BACK: &str = r#"
import json, sys
import numpy as np
def ours(dt):
    """A numpy dtype under brickvol's name for it (u8, i16, f32, ...)."""
    return {"u": "u", "i": "i", "f": "f"}.get(dt.kind, dt.kind) + str(8 * dt.itemsize)
out = []
for p in sys.argv[1:]:
    if p.endswith(".vtk"):
        import vtk
        from vtk.util import numpy_support as ns
        r = vtk.vtkStructuredPointsReader()
        r.SetFileName(p)
        r.Update()
        img = r.GetOutput()
        s = img.GetPointData().GetScalars()
        dims, sp, org = list(img.GetDimensions()), list(img.GetSpacing()), list(img.GetOrigin())
        a = ns.vtk_to_numpy(s)
        dtype, a = ours(a.dtype), a.astype(np.float64).ravel()
    else:
        import nrrd
        data, h = nrrd.read(p, index_order="F")
        dims = list(data.shape)
        sp = [float(np.linalg.norm(v)) for v in h["space directions"]]
        org = [float(v) for v in h["space origin"]]
        dtype, a = ours(data.dtype), data.ravel(order="F").astype(np.float64)
    w = (np.arange(a.size) % 97 + 1).astype(np.float64)
    fin = np.isfinite(a)
    out.append({"path": p, "dims": dims, "spacing": sp, "origin": org, "dtype": dtype,
                "sum": float(a[fin].sum()), "wsum": float((a[fin] * w[fin]).sum()),
                "abs_wsum": float(np.abs(a[fin] * w[fin]).sum()),
                "nan": int(np.isnan(a).sum()), "min": float(a[fin].min()), "max": float(a[fin].max())})
print(json.dumps(out))
"#;

/// What brickvol wrote: the same statistics, with voxel-order-sensitive weights.
#[derive(Debug)]
struct Written {
    path: PathBuf,
    grid: brickvol_volume::Grid,
    scalar: &'static str,
    sum: f64,
    wsum: f64,
    nan: u64,
    min: f64,
    max: f64,
}

/// Copies `src` into `dst` with brickvol's writer, slice by slice, recording statistics.
fn copy_volume(src: &Path, dst: &Path) -> Written {
    let mut r = open(src, &OpenOptions::default()).unwrap();
    let info = r.info().clone();
    let mut w = brickvol_volume::create_writer(dst, info.grid, info.scalar).unwrap();
    let mut slice = vec![0u8; info.slice_bytes()];
    let (mut sum, mut wsum, mut nan) = (0.0, 0.0, 0);
    let (mut min, mut max) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut index = 0u64;
    for z in 0..info.grid.dims[2] {
        r.read_slices(z, &mut slice).unwrap();
        w.write_slices(&slice).unwrap();
        let values: Vec<f64> = with_scalar!(info.scalar, T => {
            bytemuck::cast_slice::<u8, T>(&slice).iter().map(|v| v.to_f64()).collect()
        });
        for v in values {
            if v.is_nan() {
                nan += 1;
            } else if v.is_finite() {
                sum += v;
                wsum += v * (index % 97 + 1) as f64;
                min = min.min(v);
                max = max.max(v);
            }
            index += 1;
        }
    }
    w.finish().unwrap();
    Written {
        path: dst.into(),
        grid: info.grid,
        scalar: info.scalar.name(),
        sum,
        wsum,
        nan,
        min,
        max,
    }
}

#[test]
#[ignore = "needs data/real: run scripts/fetch-real-data.sh"]
fn brickvol_writers_are_read_by_vtk_and_pynrrd() {
    let dir = data_dir();
    let python = dir.join("venv/bin/python");
    let sources = [
        "files/anatomical.nii",
        "files/image_10426.nii.gz",
        "files/standard.nii.gz",
        "files/functional.vol0.nii",
    ];
    let ready = python.exists()
        && sources.iter().all(|s| dir.join(s).exists())
        && std::process::Command::new(&python)
            .args(["-c", "import vtk, nrrd"])
            .output()
            .is_ok_and(|o| o.status.success());
    if !ready {
        missing(&format!(
            "no {} with vtk and pynrrd, or no real files in {}",
            python.display(),
            dir.display()
        ));
    }
    let out = tempfile::tempdir().unwrap();
    let mut written = Vec::new();
    for s in sources {
        let stem = Path::new(s).file_name().unwrap().to_string_lossy();
        let stem = stem.split('.').next().unwrap().to_string();
        for ext in ["vtk", "nrrd"] {
            written.push(copy_volume(
                &dir.join(s),
                &out.path().join(format!("{stem}.{ext}")),
            ));
        }
    }
    let result = std::process::Command::new(&python)
        .arg("-c")
        .arg(READ_BACK)
        .args(written.iter().map(|w| &w.path))
        .output()
        .unwrap();
    assert!(
        result.status.success(),
        "reading back failed: {}",
        String::from_utf8_lossy(&result.stderr)
    );
    let seen: Value = serde_json::from_slice(&result.stdout).unwrap();
    let seen = seen.as_array().unwrap();
    assert_eq!(seen.len(), written.len());
    let mut failures = Vec::new();
    for (w, s) in written.iter().zip(seen) {
        let mut problems = Vec::new();
        let dims: Vec<usize> = s["dims"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        if dims != w.grid.dims.to_vec() {
            problems.push(format!("dims {dims:?}"));
        }
        if s["dtype"].as_str() != Some(w.scalar) {
            problems.push(format!("type {} vs {} written", s["dtype"], w.scalar));
        }
        for a in 0..3 {
            if !close(f(&s["spacing"][a]), w.grid.spacing[a], 1e-12) {
                problems.push(format!("spacing {}", s["spacing"]));
            }
            if !close(f(&s["origin"][a]), w.grid.origin[a], 1e-12) {
                problems.push(format!("origin {}", s["origin"]));
            }
        }
        let scale = f(&s["abs_wsum"]).max(1.0);
        if (f(&s["sum"]) - w.sum).abs() > 1e-9 * scale
            || (f(&s["wsum"]) - w.wsum).abs() > 1e-9 * scale
        {
            problems.push(format!(
                "sums {} {} vs {} {}",
                s["sum"], s["wsum"], w.sum, w.wsum
            ));
        }
        if f(&s["min"]) != w.min || f(&s["max"]) != w.max || s["nan"].as_u64() != Some(w.nan) {
            problems.push(format!("range/NaN {} {} {}", s["min"], s["max"], s["nan"]));
        }
        let name = w.path.file_name().unwrap().to_string_lossy();
        if problems.is_empty() {
            println!(
                "ok   {name} ({}, {:?}) read back as {} by {}",
                w.scalar,
                w.grid.dims,
                s["dtype"].as_str().unwrap_or("?"),
                if name.ends_with(".vtk") {
                    "VTK vtkStructuredPointsReader"
                } else {
                    "pynrrd"
                }
            );
        } else {
            println!("FAIL {name}: {}", problems.join("; "));
            failures.push(format!("{name}: {}", problems.join("; ")));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
