//! `brickvol iso`: the isosurface of a store level as a mesh file — the sphere's closed surface of
//! Euler characteristic 2 and area 4πR² through every format, the torus's 0, the methods, levels
//! and `--tolerance`, the `--json` statistics, awkward data (NaN and ±Inf, one voxel thick, u16
//! extremes, the CT phantom), and every refusal.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use crate::common::*;
use brickvol_iso::{IsoOptions, Mesh, MeshFormat, read_mesh};
use brickvol_store::Store;
use brickvol_synthetic::{Sphere, Torus};

/// `brickvol build synthetic:NAME --dims DIMS --brick BRICK -o DIR/FILE`.
fn synthetic_store(dir: &Path, name: &str, dims: &str, brick: &str, file: &str) -> PathBuf {
    let store = dir.join(file);
    ok(&[
        "build",
        &format!("synthetic:{name}"),
        "--dims",
        dims,
        "--brick",
        brick,
        "-o",
        s(&store),
    ]);
    store
}

/// The `sphere` dataset at 33³ in bricks of 16 (3 × 3 × 3 bricks at level 0, levels 33³, 17³ and
/// 9³): centre (16, 16, 16), radius 0.35 · 32 = 11.2 in world units (unit spacing, origin 0).
fn sphere_store(dir: &Path) -> PathBuf {
    synthetic_store(dir, "sphere", "33,33,33", "16", "sphere.bvol")
}

/// Runs `brickvol iso ARGS --json`, asserts it succeeded and printed only the JSON object.
fn iso_json(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["iso"];
    all.extend_from_slice(args);
    all.push("--json");
    let o = ok(&all);
    assert!(o.stderr.is_empty(), "--json says nothing else:\n{o}");
    serde_json::from_str(&o.stdout).unwrap_or_else(|e| panic!("--json is not JSON ({e}):\n{o}"))
}

fn count(j: &serde_json::Value, key: &str) -> usize {
    j[key]
        .as_u64()
        .unwrap_or_else(|| panic!("{key} is not a count: {j}")) as usize
}

fn num(j: &serde_json::Value, key: &str) -> f64 {
    j[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number: {j}"))
}

fn read_back(path: &Path, format: MeshFormat) -> Mesh {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    read_mesh(&mut std::io::BufReader::new(file), format)
        .unwrap_or_else(|e| panic!("{} does not read back: {e}", path.display()))
}

/// Every triangle as its corner positions (bits), rotated to start at the smallest: equal sets
/// are equal surfaces, winding included, whatever the vertex numbering (STL has none of its own).
fn corner_set(m: &Mesh) -> BTreeSet<[[u32; 3]; 3]> {
    m.triangles
        .iter()
        .map(|t| {
            let c = t.map(|i| m.positions[i as usize].map(f32::to_bits));
            let r = (0..3).min_by_key(|&k| c[k]).unwrap();
            [c[r], c[(r + 1) % 3], c[(r + 2) % 3]]
        })
        .collect()
}

/// Asserts no position or normal of `m` is NaN or infinite.
fn assert_finite(m: &Mesh, what: &str) {
    let bad = m
        .positions
        .iter()
        .chain(&m.normals)
        .filter(|v| v.iter().any(|c| !c.is_finite()))
        .count();
    assert_eq!(bad, 0, "{what}: {bad} positions or normals are not finite");
}

/// The sphere at iso 0 through every output format. Each file reads back with the triangle and
/// vertex counts the JSON reports (STL stores no shared vertices; its reader merges equal
/// positions, which gives the mesh's vertices back because they are all distinct), the same
/// triangles bit for bit, wound the same way, and the encoding `--ascii` asks for.
///
/// The `sphere` dataset is a signed distance, negative inside the ball; our inside is
/// `value ≥ iso`, so at iso 0 the region "inside" the surface is the outside of the ball. The
/// surface is the same sphere, but it is oriented out of that region, that is into the ball: the
/// signed volume is −4/3·πR³ and every normal points to the centre.
///
/// Tolerances, for unit cells and R = 11.2: each vertex is the linear interpolation of the
/// distance along a cell edge, off the sphere by at most the sagitta h²/(8R) = 0.011 (0.1 % of R,
/// 0.2 % of the area, 0.3 % of the volume), and the flat triangles inscribed in it (at most √2
/// across) lose about s²/(8R²) = 0.2 % more. So 1 % on the area and on the volume (measured:
/// −0.25 % and −0.47 %). The PLY file is exactly the library's mesh from `isosurface`.
#[test]
fn sphere_reads_back_closed_with_area_four_pi_r_squared_in_every_format() {
    let dir = tempfile::tempdir().unwrap();
    let store = sphere_store(dir.path());
    let sphere = Sphere::for_dims([33, 33, 33]);
    assert_eq!((sphere.centre, sphere.radius), ([16.0; 3], 11.2));
    let area = sphere.area();
    let volume = 4.0 / 3.0 * std::f64::consts::PI * sphere.radius.powi(3);

    let formats = [
        ("sphere.ply", false, MeshFormat::PlyBinary),
        ("sphere-ascii.ply", true, MeshFormat::PlyAscii),
        ("sphere.obj", false, MeshFormat::Obj),
        ("sphere.vtk", false, MeshFormat::Vtk),
        ("sphere.stl", false, MeshFormat::Stl),
        ("sphere-ascii.stl", true, MeshFormat::StlAscii),
    ];
    let mut reference: Option<(serde_json::Value, Mesh)> = None;
    for (name, ascii, format) in formats {
        let path = dir.path().join(name);
        let mut args = vec![s(&store), "--iso", "0", "-o", s(&path)];
        if ascii {
            args.push("--ascii");
        }
        let j = iso_json(&args);
        let what = format!("{format} ({name})");
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(
            j["bytes_written"].as_u64(),
            Some(bytes.len() as u64),
            "{what}"
        );
        assert_eq!(j["output"], s(&path), "{what}");
        // The encoding: a reader accepts either, so look at the bytes.
        let head = String::from_utf8_lossy(&bytes[..bytes.len().min(80)]).into_owned();
        match format {
            MeshFormat::PlyBinary => assert!(
                head.starts_with("ply\nformat binary_little_endian 1.0\n"),
                "{what}: {head:?}"
            ),
            MeshFormat::PlyAscii => {
                assert!(
                    head.starts_with("ply\nformat ascii 1.0\n"),
                    "{what}: {head:?}"
                )
            }
            MeshFormat::Vtk => assert!(
                head.starts_with("# vtk DataFile Version 3.0\n"),
                "{what}: {head:?}"
            ),
            MeshFormat::StlAscii => assert!(head.starts_with("solid"), "{what}: {head:?}"),
            // Binary STL: an 80-byte header, the triangle count, 50 bytes a triangle.
            MeshFormat::Stl => {
                let n = u32::from_le_bytes(bytes[80..84].try_into().unwrap()) as usize;
                assert_eq!(n, count(&j, "triangles"), "{what}");
                assert_eq!(bytes.len(), 84 + 50 * n, "{what}");
            }
            MeshFormat::Obj => assert!(
                bytes.starts_with(b"#") || bytes.starts_with(b"v "),
                "{what}"
            ),
        }
        let m = read_back(&path, format);
        assert_eq!(m.triangle_count(), count(&j, "triangles"), "{what}");
        assert_eq!(m.vertex_count(), count(&j, "vertices"), "{what}");
        let t = m.topology();
        assert!(t.is_closed_manifold(), "{what}: {t:?}");
        assert_eq!(t.euler, 2, "{what}");
        assert_finite(&m, &what);
        match format {
            MeshFormat::Stl | MeshFormat::StlAscii => {
                assert!(m.normals.is_empty(), "{what}: STL has facet normals only")
            }
            _ => assert_eq!(m.normals.len(), m.vertex_count(), "{what}: vertex normals"),
        }
        match &reference {
            None => reference = Some((j, m)),
            Some((j0, m0)) => {
                for key in ["triangles", "vertices", "euler", "area", "volume"] {
                    assert_eq!(j[key], j0[key], "{what}: {key}");
                }
                assert_eq!(corner_set(&m), corner_set(m0), "{what}: the same triangles");
            }
        }
    }
    let (j, m) = reference.unwrap();
    assert_eq!(j["iso"], 0.0);
    assert_eq!(j["level"], 0);
    assert_eq!(j["method"], "mc33");
    assert_eq!(j["euler"], 2);
    assert_eq!(j["closed"], true);
    assert_eq!(j["edge_manifold"], true);
    assert_eq!(j["topology"]["boundary_edges"], 0);
    assert_eq!(j["topology"]["misoriented_edges"], 0);
    assert!(
        (num(&j, "area") - area).abs() / area < 0.01,
        "area {} vs 4πR² = {area}",
        j["area"]
    );
    assert!(
        (num(&j, "area") - m.area()).abs() < 1e-6 * area,
        "the JSON's area is the file's"
    );
    let v = num(&j, "volume");
    assert!(
        v < 0.0,
        "oriented into the ball, the volume is negative: {v}"
    );
    assert!(
        (-v - volume).abs() / volume < 0.01,
        "volume {v} vs −4/3·πR³ = {}",
        -volume
    );
    let c = sphere.centre;
    let outward = m
        .positions
        .iter()
        .zip(&m.normals)
        .filter(|(p, n)| {
            (0..3)
                .map(|k| (p[k] as f64 - c[k]) * n[k] as f64)
                .sum::<f64>()
                >= 0.0
        })
        .count();
    assert_eq!(outward, 0, "every normal points into the ball");

    // The CLI writes the library's mesh: vertex for vertex, normal for normal, in order.
    let opened = Store::open(&store).unwrap();
    let (lib, stats) = brickvol_iso::isosurface(&opened, &IsoOptions::default()).unwrap();
    assert_eq!(stats.triangles, count(&j, "triangles"));
    assert!(lib == m, "binary PLY differs from brickvol_iso::isosurface");
}

/// The torus (about z, R = 0.3 · 32 = 9.6, r = 0.12 · 32 = 3.84 on 33 × 33 × 17) is closed with
/// Euler characteristic 0, by every method, and its area is 4π²Rr within 1 % (the sphere's
/// reasoning with the tube's smaller radius of curvature: h²/(8r) = 0.033, 0.9 %; measured
/// −0.4 %).
#[test]
fn torus_has_euler_characteristic_zero() {
    let dir = tempfile::tempdir().unwrap();
    let store = synthetic_store(dir.path(), "torus", "33,33,17", "16", "torus.bvol");
    let torus = Torus::for_dims([33, 33, 17]);
    assert_eq!((torus.major, torus.minor), (0.3 * 32.0, 0.12 * 32.0));
    let area = 4.0 * std::f64::consts::PI.powi(2) * torus.major * torus.minor;
    for method in ["mc33", "mc-classic", "tetra"] {
        let j = iso_json(&[s(&store), "--iso", "0", "--method", method]);
        assert_eq!(j["method"], method);
        assert_eq!(j["euler"], 0, "{method}: {j}");
        assert_eq!(j["closed"], true, "{method}: {j}");
        assert!(
            (num(&j, "area") - area).abs() / area < 0.01,
            "{method}: area {} vs 4π²Rr = {area}",
            j["area"]
        );
    }
}

/// `--method`, `--level`, `--tolerance`, `--no-normals`, `--threads` and `--repeat` on the sphere.
///
/// mc-classic needs no ambiguous face here and gives the same closed sphere; tetra cuts every
/// cube into six tetrahedra, so it makes about three times the triangles of the same surface
/// (area within the same 1 %; measured +0.2 % against mc33). Each level halves the voxels along
/// an axis, so it has about a quarter of the triangles; the surface stays a closed sphere in
/// world units, its area within 3 % at level 1 (cells of 2 units: four times the h² error, plus
/// the box filter; measured −1.4 %). `--tolerance E --single-level` picks the coarsest level whose
/// crossing bricks (min < iso ≤ max in the index) all have `error_max ≤ E`, computed here from
/// the store's records; a tolerance beyond every bound picks the coarsest level.
#[test]
fn methods_levels_and_tolerance_change_the_mesh_as_documented() {
    let dir = tempfile::tempdir().unwrap();
    let store = sphere_store(dir.path());
    let area = Sphere::for_dims([33, 33, 33]).area();
    let base = iso_json(&[s(&store), "--iso", "0"]);
    let triangles = count(&base, "triangles");
    for (method, low, high) in [("mc-classic", 1, 1), ("tetra", 2, 4)] {
        let j = iso_json(&[s(&store), "--iso", "0", "--method", method]);
        assert_eq!(j["method"], method);
        assert_eq!(
            (j["euler"].as_i64(), j["closed"].as_bool()),
            (Some(2), Some(true))
        );
        let t = count(&j, "triangles");
        assert!(
            (low * triangles..=high * triangles).contains(&t),
            "{method}: {t} triangles vs mc33's {triangles}"
        );
        assert!(
            (num(&j, "area") - area).abs() / area < 0.01,
            "{method}: {j}"
        );
    }
    assert_eq!(base["tunnels"], 0, "a sphere has no tunnel");

    let mut previous = triangles;
    for level in [1usize, 2] {
        let j = iso_json(&[s(&store), "--iso", "0", "--level", &level.to_string()]);
        assert_eq!(j["level"], level);
        let t = count(&j, "triangles");
        assert!(
            t < previous / 2 && t > previous / 8,
            "level {level}: {t} triangles, the level above {previous}"
        );
        previous = t;
        assert_eq!(
            (j["euler"].as_i64(), j["closed"].as_bool()),
            (Some(2), Some(true))
        );
        assert!(num(&j, "volume") < 0.0);
        if level == 1 {
            assert!((num(&j, "area") - area).abs() / area < 0.03, "level 1: {j}");
        }
    }

    // The level --tolerance must pick, from the index.
    let opened = Store::open(&store).unwrap();
    let levels = opened.level_count();
    assert_eq!(levels, 3);
    let worst: Vec<f64> = (0..levels)
        .map(|l| {
            opened
                .records()
                .iter()
                .filter(|r| r.level as usize == l && r.may_cross(0.0))
                .map(|r| f64::from(r.error_max))
                .fold(0.0, f64::max)
        })
        .collect();
    assert_eq!(worst[0], 0.0, "level 0 is exact");
    assert!(
        worst[0] < worst[1] && worst[1] < worst[2],
        "coarser levels have larger bounds: {worst:?}"
    );
    let pick = |tol: f64| -> usize {
        let j = iso_json(&[
            s(&store),
            "--iso",
            "0",
            "--tolerance",
            &tol.to_string(),
            "--single-level",
        ]);
        assert_eq!(j["mixed"], false);
        count(&j, "level")
    };
    assert_eq!(pick(0.0), 0);
    assert_eq!(pick(worst[1] * 0.99), 0);
    assert_eq!(pick(worst[1]), 1);
    assert_eq!(pick(worst[2] * 0.99), 1);
    assert_eq!(pick(worst[2]), 2);
    assert_eq!(
        pick(1e30),
        levels - 1,
        "a huge tolerance picks the coarsest"
    );

    // --no-normals: the same triangles, no normals in the file.
    let (with, without) = (dir.path().join("n.ply"), dir.path().join("nn.ply"));
    ok(&["iso", s(&store), "--iso", "0", "-o", s(&with)]);
    ok(&[
        "iso",
        s(&store),
        "--iso",
        "0",
        "-o",
        s(&without),
        "--no-normals",
    ]);
    let (a, b) = (
        read_back(&with, MeshFormat::PlyBinary),
        read_back(&without, MeshFormat::PlyBinary),
    );
    assert!(b.normals.is_empty() && a.normals.len() == a.vertex_count());
    assert_eq!((a.positions, a.triangles), (b.positions, b.triangles));

    // The mesh does not depend on the thread count (bricks are merged in cut order).
    let one = dir.path().join("t1.ply");
    ok(&[
        "iso",
        s(&store),
        "--iso",
        "0",
        "-o",
        s(&one),
        "--threads",
        "1",
    ]);
    let j = iso_json(&[s(&store), "--iso", "0", "--threads", "2"]);
    assert_eq!(j["threads"], 2);
    assert!(
        std::fs::read(&one).unwrap() == std::fs::read(&with).unwrap(),
        "one thread writes the file the default threads write"
    );

    // --repeat: every run's time, the median of the warm ones (all but the first).
    let j = iso_json(&[s(&store), "--iso", "0", "--repeat", "3"]);
    let runs: Vec<f64> = serde_json::from_value(j["runs"].clone()).unwrap();
    assert_eq!(runs.len(), 3);
    let median = num(&j, "median_seconds");
    assert!(runs[1..].contains(&median), "{median} of {runs:?}");
    assert_eq!(j["triangles"], base["triangles"]);

    // Without --json: a summary on stdout, nothing else.
    let o = ok(&["iso", s(&store), "--iso", "0"]);
    assert!(
        o.stdout.contains(&format!("{triangles} triangles"))
            && o.stdout.contains("closed, Euler characteristic 2"),
        "{o}"
    );
}

/// Every documented key of `--json` is there with its type; the brick counts add up; an
/// isovalue outside the data reads no brick and makes an empty mesh (exit 0).
#[test]
fn json_has_every_key_and_the_brick_counts_add_up() {
    let dir = tempfile::tempdir().unwrap();
    let store = sphere_store(dir.path());
    let j = iso_json(&[s(&store), "--iso", "0"]);
    for key in [
        "triangles",
        "vertices",
        "bricks_visited",
        "bricks_skipped",
        "bricks_total",
        "bricks_empty",
        "cells_classified",
        "cells_trimmed",
        "cells_active",
        "tunnels",
        "euler",
        "level",
        "peak_rss_bytes",
    ] {
        assert!(j[key].is_u64() || j[key].is_i64(), "{key}: {j}");
    }
    for key in ["seconds", "median_seconds", "area", "volume", "iso"] {
        assert!(j[key].is_f64(), "{key}: {j}");
    }
    for key in ["closed", "edge_manifold"] {
        assert!(j[key].is_boolean(), "{key}: {j}");
    }
    assert!(j["method"].is_string());
    assert!(j["runs"].is_array());
    assert!(j["bytes_written"].is_null(), "no -o, nothing written: {j}");
    for key in ["cut", "extract", "merge"] {
        assert!(num(&j["phases"], key) >= 0.0, "phases.{key}: {j}");
    }
    for key in [
        "vertices",
        "edges",
        "faces",
        "euler",
        "boundary_edges",
        "non_manifold_edges",
        "misoriented_edges",
        "degenerate",
    ] {
        assert!(j["topology"][key].is_number(), "topology.{key}: {j}");
    }
    let phases: f64 = ["cut", "extract", "merge"]
        .iter()
        .map(|k| num(&j["phases"], k))
        .sum();
    assert!(
        (phases - num(&j, "seconds")).abs() < 1e-6,
        "the phases make up the time: {j}"
    );
    assert_eq!(count(&j["topology"], "faces"), count(&j, "triangles"));
    assert_eq!(j["topology"]["euler"], j["euler"]);
    assert!(count(&j, "peak_rss_bytes") > 0);
    // 3³ bricks; the sphere (4.8..27.2 on each axis) crosses the 2³ bricks below 32.
    assert_eq!(count(&j, "bricks_total"), 27);
    assert_eq!(count(&j, "bricks_visited"), 8, "{j}");
    assert_eq!(
        count(&j, "bricks_visited") + count(&j, "bricks_skipped"),
        count(&j, "bricks_total")
    );
    assert!(count(&j, "bricks_empty") <= count(&j, "bricks_visited"));
    assert!(count(&j, "cells_active") > 0);
    assert!(count(&j, "cells_active") <= count(&j, "cells_classified"));

    // Above the largest distance (16√3 − 11.2 = 16.5): nothing can cross.
    let o = dir.path().join("none.ply");
    let j = iso_json(&[s(&store), "--iso", "100", "-o", s(&o)]);
    assert_eq!((count(&j, "triangles"), count(&j, "vertices")), (0, 0));
    assert_eq!(count(&j, "bricks_visited"), 0);
    assert_eq!(count(&j, "bricks_skipped"), 27);
    assert_eq!(count(&j, "cells_classified"), 0);
    assert_eq!(read_back(&o, MeshFormat::PlyBinary).triangle_count(), 0);
}

/// Every refusal is one `error:` line naming the flag or the file and what would be accepted,
/// with exit 2; none writes a file, leaves a temporary behind, writes into the store or changes
/// the file at -o. A run that fails midway (a damaged brick) leaves the old output as it was; a
/// run that succeeds replaces it.
#[test]
fn iso_errors_name_the_problem_and_leave_the_output_alone() {
    let dir = tempfile::tempdir().unwrap();
    let store = small_store(dir.path(), "s.bvol"); // u8 ramp, 20³, three levels
    let st = s(&store);
    let out = dir.path().join("o.ply");
    std::fs::write(&out, b"mine").unwrap();
    let o = s(&out);
    // (`--iso -inf` is read by clap as the flags -i -n -f; the `=` form passes it as a value.)
    for bad in ["--iso=nan", "--iso=NaN", "--iso=inf", "--iso=-inf"] {
        fails(
            &["iso", st, bad, "-o", o],
            &["--iso", "give a finite isovalue"],
        );
    }
    fails(&["iso", st, "-o", o], &["--iso", "required"]);
    fails(&["iso", st, "--iso", "x", "-o", o], &["--iso", "x"]);
    for name in ["o.xyz", "o", "o.ply.tmp"] {
        fails(
            &["iso", st, "--iso", "50", "-o", s(&dir.path().join(name))],
            &[name, ".ply", ".obj", ".vtk", ".stl"],
        );
    }
    fails(
        &[
            "iso",
            s(&dir.path().join("none.bvol")),
            "--iso",
            "50",
            "-o",
            o,
        ],
        &["cannot open", "none.bvol"],
    );
    fails(
        &["iso", st, "--iso", "50", "--level", "3", "-o", o],
        &["level 3", "levels 0..=2"],
    );
    fails(
        &[
            "iso",
            st,
            "--iso",
            "50",
            "--level",
            "1",
            "--tolerance",
            "1",
            "-o",
            o,
        ],
        &["--level", "--tolerance", "cannot be used with"],
    );
    for bad in ["-1", "nan", "inf"] {
        fails(
            &[
                "iso",
                st,
                "--iso",
                "50",
                &format!("--tolerance={bad}"),
                "-o",
                o,
            ],
            &["--tolerance", "≥ 0"],
        );
    }
    // Mixed levels: mc33 only; a focus is three finite numbers and a radius a positive distance.
    for method in ["tetra", "mc-classic"] {
        fails(
            &[
                "iso",
                st,
                "--iso",
                "50",
                "--tolerance",
                "1",
                "--method",
                method,
                "-o",
                o,
            ],
            &["--method", method, "mixed levels", "--single-level"],
        );
    }
    for bad in ["1,2", "1,2,x", "1,2,3,4", "1,nan,3"] {
        fails(
            &["iso", st, "--iso", "50", &format!("--focus={bad}"), "-o", o],
            &["--focus", "X,Y,Z"],
        );
    }
    for bad in ["0", "-3", "nan"] {
        fails(
            &[
                "iso",
                st,
                "--iso",
                "50",
                "--focus",
                "1,2,3",
                &format!("--focus-radius={bad}"),
                "-o",
                o,
            ],
            &["--focus-radius", "> 0"],
        );
    }
    fails(
        &["iso", st, "--iso", "50", "--single-level", "-o", o],
        &["--single-level", "--tolerance"],
    );
    fails(
        &[
            "iso", st, "--iso", "50", "--level", "1", "--focus", "1,2,3", "-o", o,
        ],
        &["--level", "--focus", "cannot be used with"],
    );
    fails(
        &["iso", st, "--iso", "50", "--repeat", "0", "-o", o],
        &["--repeat 0", "≥ 1"],
    );
    fails(
        &["iso", st, "--iso", "50", "--cache", "0", "-o", o],
        &["--cache 0", "positive"],
    );
    fails(
        &["iso", st, "--iso", "50", "--threads", "0", "-o", o],
        &["--threads 0"],
    );
    fails(
        &["iso", st, "--iso", "50", "--method", "mc99", "-o", o],
        &["--method", "mc33", "mc-classic", "tetra"],
    );
    fails(
        &["iso", st, "--iso", "50", "-o", s(&store.join("m.ply"))],
        &["inside the store"],
    );
    assert_file(&out, b"mine");
    assert_eq!(
        names_in(dir.path()),
        ["in-s.bvol.raw", "o.ply", "s.bvol"],
        "no refusal wrote a file"
    );
    assert_eq!(store_files(), names_in(&store));
    assert_no_leftovers(dir.path());

    // Midway: every level-0 payload damaged, so the extraction fails after the output was
    // checked and before it is written.
    let mut flipped = 0;
    for r in index_records(&store) {
        if r.level == 0 && r.length > 0 {
            flip_byte(&store.join("data.bin"), r.offset + u64::from(r.length) / 2);
            flipped += 1;
        }
    }
    assert!(flipped > 0);
    fails_midway(
        &["iso", st, "--iso", "50", "-o", o],
        &["cannot extract the isosurface", "checksum"],
    );
    assert_file(&out, b"mine");
    assert_no_leftovers(dir.path());

    // Success replaces the file; negative isovalues are values, not flags.
    let fine = sphere_store(dir.path());
    let j = iso_json(&[s(&fine), "--iso", "-3", "-o", o]);
    assert!(count(&j, "triangles") > 0);
    assert!(std::fs::read(&out).unwrap().starts_with(b"ply\n"));
    assert_no_leftovers(dir.path());
}

/// Awkward data. `nan-inf` (the sphere's distance with an all-NaN octant and scattered NaN, +Inf
/// and −Inf voxels): cells with a non-finite corner are left out and counted, and no position or
/// normal in the file is NaN or infinite. `thin` (one voxel thick) has no cell: 0 triangles,
/// exit 0, a valid empty file. `u16-extremes` at iso 32768: the ramp band (x from 0 to 65535 over
/// 16 voxels) crosses at x = 7 + (32768 − 30583)/(34952 − 30583) = 7.50011 in every row;
/// every vertex lies in the volume. The CT phantom (i16, 11.2 × 11.2 × 39 mm voxels, origin
/// off zero) at 300 HU: every vertex inside the world box of the voxel centres, in mm.
#[test]
fn awkward_data_gives_finite_meshes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();

    let store = synthetic_store(d, "nan-inf", "32,32,32", "16", "nan.bvol");
    let path = d.join("nan.ply");
    let j = iso_json(&[s(&store), "--iso", "0", "-o", s(&path)]);
    assert!(count(&j, "triangles") > 1000, "{j}");
    assert!(count(&j, "cells_non_finite") > 0, "{j}");
    let m = read_back(&path, MeshFormat::PlyBinary);
    assert_eq!(m.triangle_count(), count(&j, "triangles"));
    assert_eq!(m.normals.len(), m.vertex_count());
    assert_finite(&m, "nan-inf");
    assert!(num(&j, "area").is_finite() && num(&j, "volume").is_finite());

    let store = synthetic_store(d, "thin", "24,20,1", "16", "thin.bvol");
    let path = d.join("thin.obj");
    let j = iso_json(&[s(&store), "--iso", "0", "-o", s(&path)]);
    assert_eq!(
        (count(&j, "triangles"), count(&j, "vertices")),
        (0, 0),
        "{j}"
    );
    assert_eq!(count(&j, "cells_classified"), 0);
    assert_eq!(read_back(&path, MeshFormat::Obj).triangle_count(), 0);

    let store = synthetic_store(d, "u16-extremes", "16,16,8", "8", "u16.bvol");
    let path = d.join("u16.ply");
    let j = iso_json(&[s(&store), "--iso", "32768", "-o", s(&path)]);
    assert_eq!(j["edge_manifold"], true, "{j}");
    let m = read_back(&path, MeshFormat::PlyBinary);
    assert_finite(&m, "u16-extremes");
    assert!(m.positions.iter().all(|p| {
        (0.0..=15.0).contains(&p[0]) && (0.0..=15.0).contains(&p[1]) && (0.0..=7.0).contains(&p[2])
    }));
    let want = 7.0 + (32768.0 - 30583.0) / (34952.0 - 30583.0);
    let rows: BTreeSet<[u32; 2]> = m
        .positions
        .iter()
        .filter(|p| p[1] > 4.0 && p[1] < 7.0 && (f64::from(p[0]) - want).abs() < 1e-4)
        .map(|p| [p[1].to_bits(), p[2].to_bits()])
        .collect();
    assert_eq!(
        rows.len(),
        2 * 8,
        "rows y = 5, 6 of the ramp band, 8 slices"
    );

    let store = synthetic_store(d, "ct-phantom", "32,32,48", "16", "ct.bvol");
    let info = info_json(&store);
    let spacing: [f64; 3] = serde_json::from_value(info["spacing"].clone()).unwrap();
    let origin: [f64; 3] = serde_json::from_value(info["origin"].clone()).unwrap();
    let dims = [32.0, 32.0, 48.0];
    let path = d.join("ct.stl");
    let j = iso_json(&[s(&store), "--iso", "300", "-o", s(&path)]);
    assert!(count(&j, "triangles") > 1000, "{j}");
    let m = read_back(&path, MeshFormat::Stl);
    assert_eq!(m.triangle_count(), count(&j, "triangles"));
    assert_finite(&m, "ct-phantom");
    for p in &m.positions {
        for k in 0..3 {
            let (lo, hi) = (origin[k], origin[k] + (dims[k] - 1.0) * spacing[k]);
            let v = f64::from(p[k]);
            assert!(
                v >= lo - 1e-3 && v <= hi + 1e-3,
                "{p:?} outside the world box on axis {k}: {lo}..{hi}"
            );
        }
    }
}

/// Mixed levels from the command line. `--focus` refines near a point: the surface is one closed
/// sphere (no crack where levels meet), with fewer triangles than level 0 and more than level 1,
/// and the JSON says how many bricks of each level were polygonised. `--tolerance 0` is level 0
/// exactly; a tolerance beyond every bound takes the coarsest bricks, still closed. (A sphere's
/// distance field has the same bound in every brick of a level, so mixing by tolerance is tested
/// on a rippled field in the iso crate.)
#[test]
fn mixed_levels_from_the_command_line_are_closed() {
    let dir = tempfile::tempdir().unwrap();
    let store = synthetic_store(dir.path(), "sphere", "96,96,96", "8", "ball.bvol");
    let area = Sphere::for_dims([96, 96, 96]).area();
    let closed = |j: &serde_json::Value| {
        assert_eq!(
            (j["euler"].as_i64(), j["closed"].as_bool()),
            (Some(2), Some(true)),
            "{j}"
        );
    };
    let per_level = |j: &serde_json::Value| -> Vec<u64> {
        j["lod_leaves"]
            .as_array()
            .unwrap_or_else(|| panic!("lod_leaves: {j}"))
            .iter()
            .map(|x| x.as_u64().unwrap())
            .collect()
    };
    let t0 = count(&iso_json(&[s(&store), "--iso", "0"]), "triangles");
    let t1 = count(
        &iso_json(&[s(&store), "--iso", "0", "--level", "1"]),
        "triangles",
    );

    let ply = dir.path().join("mixed.ply");
    let j = iso_json(&[
        s(&store),
        "--iso",
        "0",
        "--focus",
        "0,0,0",
        "--focus-radius",
        "40",
        "-o",
        s(&ply),
    ]);
    assert_eq!(j["mixed"], true);
    let per = per_level(&j);
    assert!(
        per[0] > 0 && per[1] > 0,
        "levels 0 and 1 both used: {per:?}"
    );
    closed(&j);
    let t = count(&j, "triangles");
    assert!(t1 < t && t < t0, "{t1} < {t} < {t0}");
    let mesh = read_back(&ply, MeshFormat::PlyBinary);
    assert!(mesh.topology().is_closed_manifold());
    assert!(
        (mesh.area() - area).abs() / area < 0.03,
        "area {} for {area}",
        mesh.area()
    );
    assert_finite(&mesh, "mixed");

    let j = iso_json(&[s(&store), "--iso", "0", "--tolerance", "0"]);
    closed(&j);
    assert_eq!(count(&j, "triangles"), t0, "tolerance 0 is level 0");
    let j = iso_json(&[s(&store), "--iso", "0", "--tolerance", "1e30"]);
    closed(&j);
    let per = per_level(&j);
    assert_eq!(per[0], 0, "{per:?}");
    assert!(count(&j, "triangles") < t1);
}
