#!/usr/bin/env python3
"""Checks that the meshes `brickvol iso` writes open in VTK with what `--json` says they hold.

    /work/peers-venv/bin/python scripts/check-mesh-in-vtk.py --store STORE --iso V
        [--brickvol BIN] [--formats vtk,ply,ply-ascii,obj,stl] [--keep DIR] [--no-normals]
    /work/peers-venv/bin/python scripts/check-mesh-in-vtk.py MESH... --expect OURS.json

VTK is a peer installed beside the project (scripts/install-peers.sh), never a dependency of it.

With --store, runs `BIN iso STORE --iso V -o DIR/mesh.EXT --json` once per format (BIN: --brickvol,
else $BRICKVOL, else target/release/brickvol) into a temporary folder (or --keep DIR) and checks
each file against that run's JSON; with mesh files and --expect, checks them against one such JSON.

Readers: .vtk vtkPolyDataReader (legacy POLYDATA), .ply vtkPLYReader (binary or ASCII), .obj
vtkOBJReader, .stl vtkSTLReader. For each file:
  * points == "vertices" and triangles == "triangles" of the JSON, and every polygon a triangle
    (STL stores three corners per triangle and no shared vertices: only triangles are checked);
  * normals (unless --no-normals; STL has face normals only): one per point, unit length within
    1e-3 (zero is accepted for a vertex whose gradient vanished), and pointing the way of the
    triangles' own normals on average (dot of area-weighted face normals with vertex normals > 0);
  * the surface area from vtkMassProperties against the JSON's "area" (relative 1e-4: positions
    are stored as f32);
  * the points equal those of the first file read, within 1e-5 of the bounding box diagonal
    (every format writes the same vertex order).
Prints one line per file and exits 1 if any check fails.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import vtk
from vtk.util import numpy_support

EXT = {"vtk": ".vtk", "ply": ".ply", "ply-ascii": ".ply", "obj": ".obj", "stl": ".stl"}


def read(path):
    ext = os.path.splitext(path)[1].lower()
    reader = {".vtk": vtk.vtkPolyDataReader, ".ply": vtk.vtkPLYReader, ".obj": vtk.vtkOBJReader,
              ".stl": vtk.vtkSTLReader}.get(ext)
    if reader is None:
        sys.exit(f"{path}: unknown mesh extension (.vtk, .ply, .obj, .stl)")
    r = reader()
    r.SetFileName(path)
    if ext == ".stl":
        r.MergingOff()
    r.Update()
    out = r.GetOutput()
    if out is None or out.GetNumberOfPoints() == 0 and out.GetNumberOfPolys() == 0:
        sys.exit(f"{path}: VTK read nothing")
    return out, ext


def check(path, expect, normals, ref_points):
    poly, ext = read(path)
    fails = []
    npts, ntri = poly.GetNumberOfPoints(), poly.GetNumberOfPolys()
    cells = numpy_support.vtk_to_numpy(poly.GetPolys().GetOffsetsArray())
    sizes = np.diff(cells)
    if ntri and not np.all(sizes == 3):
        fails.append(f"{int(np.sum(sizes != 3))} polygons are not triangles")
    if ntri != expect["triangles"]:
        fails.append(f"{ntri} triangles, JSON says {expect['triangles']}")
    if ext != ".stl" and npts != expect["vertices"]:
        fails.append(f"{npts} points, JSON says {expect['vertices']}")
    pts = numpy_support.vtk_to_numpy(poly.GetPoints().GetData()).astype(np.float64)

    nrm = poly.GetPointData().GetNormals()
    has = nrm is not None and ext != ".stl"
    note = "no normals"
    if has:
        n = numpy_support.vtk_to_numpy(nrm).astype(np.float64)
        if len(n) != npts:
            fails.append(f"{len(n)} normals for {npts} points")
        else:
            length = np.linalg.norm(n, axis=1)
            bad = np.sum((np.abs(length - 1.0) > 1e-3) & (length > 0.0))
            if bad:
                fails.append(f"{bad} normals not of unit length")
            conn = numpy_support.vtk_to_numpy(poly.GetPolys().GetConnectivityArray()).reshape(-1, 3)
            a, b, c = pts[conn[:, 0]], pts[conn[:, 1]], pts[conn[:, 2]]
            face = np.cross(b - a, c - a)
            agree = np.sum(face * (n[conn[:, 0]] + n[conn[:, 1]] + n[conn[:, 2]]))
            if agree <= 0.0:
                fails.append("vertex normals point against the triangles' winding")
            note = f"{len(n):,} normals"
    if normals and not has and ext != ".stl":
        fails.append("no point normals")
    if not normals and has:
        fails.append("point normals present with --no-normals")

    mp = vtk.vtkMassProperties()
    mp.SetInputData(poly)
    mp.Update()
    area = mp.GetSurfaceArea()
    rel = (area - expect["area"]) / expect["area"] if expect["area"] else area
    if abs(rel) > 1e-4:
        fails.append(f"area {area} against {expect['area']} ({rel:+.2e})")

    if ext != ".stl":
        if ref_points is None:
            ref_points = pts
        elif ref_points.shape != pts.shape:
            fails.append("points differ in number from the first file")
        else:
            diag = np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)) or 1.0
            err = np.max(np.abs(pts - ref_points)) / diag
            if err > 1e-5:
                fails.append(f"points differ from the first file by {err:.1e} of the diagonal")

    status = "ok" if not fails else "FAIL: " + "; ".join(fails)
    print(f"{path}: {poly.GetClassName()} via {ext}, {npts:,} points, {ntri:,} triangles, {note}, "
          f"area {area:.6g} ({rel:+.1e} vs JSON): {status}")
    return not fails, ref_points


def main(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("meshes", nargs="*", help="mesh files written by `brickvol iso -o` (with --expect)")
    p.add_argument("--expect", help="the `brickvol iso --json` output the meshes came with")
    p.add_argument("--store", help="a store: write the meshes with `brickvol iso` first")
    p.add_argument("--iso", type=float, help="isovalue for --store")
    p.add_argument("--brickvol", default=os.environ.get("BRICKVOL", "target/release/brickvol"))
    p.add_argument("--formats", default="vtk,ply,ply-ascii,obj", help="for --store (default vtk,ply,ply-ascii,obj; also stl)")
    p.add_argument("--keep", help="for --store: write the meshes into this folder and keep them")
    p.add_argument("--no-normals", action="store_true", help="expect (and ask for) no normals")
    a = p.parse_args(argv)

    ok, ref = True, None
    if a.store:
        if a.iso is None:
            p.error("--store needs --iso")
        folder = a.keep or tempfile.mkdtemp(prefix="check-mesh-")
        os.makedirs(folder, exist_ok=True)
        for f in a.formats.split(","):
            if f not in EXT:
                p.error(f"unknown format {f} ({', '.join(EXT)})")
            path = os.path.join(folder, f"mesh-{f}{EXT[f]}")
            cmd = [a.brickvol, "iso", a.store, "--iso", repr(a.iso), "-o", path, "--json"]
            if f == "ply-ascii":
                cmd.append("--ascii")
            if a.no_normals:
                cmd.append("--no-normals")
            if os.path.exists(path):
                os.remove(path)
            expect = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
            good, ref = check(path, expect, not a.no_normals, ref)
            ok &= good
            if not a.keep:
                os.remove(path)
        if not a.keep:
            os.rmdir(folder)
    else:
        if not a.meshes or not a.expect:
            p.error("give mesh files and --expect OURS.json, or --store STORE --iso V")
        with open(a.expect) as fh:
            expect = json.load(fh)
        for m in a.meshes:
            good, ref = check(m, expect, not a.no_normals, ref)
            ok &= good
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main(sys.argv[1:])
