#!/usr/bin/env python3
"""Peer isosurface extractor for benchmarks: VTK's vtkFlyingEdges3D on a raw volume, timed warm.

    /work/peers-venv/bin/python scripts/vtk_iso_peer.py RAW --iso V [--dims X,Y,Z] [--type i16]
        [--spacing SX,SY,SZ] [--origin OX,OY,OZ] [--threads 2] [--backend STDThread]
        [--runs 5] [--normals both|on|off] [--no-area] [-o mesh.vtk|mesh.ply]

VTK is a peer installed beside the project (scripts/install-peers.sh), never a dependency of it.

Input: a raw little-endian volume, x fastest (as `brickvol gen` writes it). Dims, type, spacing
and origin come from the options or else from the `RAW.json` sidecar `brickvol gen` writes beside
it. The data are memory-mapped with numpy and handed to vtkImageData without a copy (the page
cache holds them after the warm-up run), so the points come out in world units, as ours.

Threads: the PyPI wheel of VTK (9.7) is built with the Sequential and STDThread SMP backends and
starts on Sequential, i.e. one thread. We ask for `--backend` (STDThread) with `--threads` (2)
through vtkSMPTools and print the backend and thread count VTK reports afterwards: an
unavailable backend falls back with a warning on stderr, and the JSON says what was used.

Filter: vtkFlyingEdges3D at one contour value, ComputeNormals on (ours computes vertex normals by
default; `--normals off` or `both` also times it without), ComputeGradients and ComputeScalars
off (we output neither), InterpolateAttributes off. Each variant runs once untimed (warm-up: page
faults of the mapping, first allocations) and then `--runs` times, each a `Modified()` +
`Update()` timed with perf_counter; the output of one run is freed by the next, as VTK does in
a pipeline.

Prints one JSON object: backend, threads, vtk version, and for each variant the median, min and
max seconds of the timed runs, every run, the warm-up, triangles, points and (unless
`--no-area`, after the timing) the surface area from vtkMassProperties, in world units².
`-o` writes the mesh of the first variant (normals on, when timed) as legacy VTK (.vtk, binary)
or binary PLY (.ply) to check against ours.
"""

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np
import vtk
from vtk.util import numpy_support

DTYPES = {"u8": "<u1", "i8": "<i1", "u16": "<u2", "i16": "<i2", "u32": "<u4", "i32": "<i4",
          "f32": "<f4", "f64": "<f8"}


def triple(text, kind):
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected three comma-separated numbers")
    return [kind(p) for p in parts]


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("raw", help="raw little-endian volume, x fastest")
    p.add_argument("--iso", type=float, required=True, help="isovalue in data units")
    p.add_argument("--dims", type=lambda s: triple(s, int), help="X,Y,Z (default: RAW.json)")
    p.add_argument("--type", choices=sorted(DTYPES), help="voxel type (default: RAW.json)")
    p.add_argument("--spacing", type=lambda s: triple(s, float), help="SX,SY,SZ (default: RAW.json or 1,1,1)")
    p.add_argument("--origin", type=lambda s: triple(s, float), help="OX,OY,OZ (default: RAW.json or 0,0,0)")
    p.add_argument("--threads", type=int, default=2, help="SMP threads (default 2)")
    p.add_argument("--backend", default="STDThread", help="vtkSMPTools backend (default STDThread)")
    p.add_argument("--runs", type=int, default=5, help="timed runs per variant after one warm-up (default 5)")
    p.add_argument("--normals", choices=["both", "on", "off"], default="both",
                   help="time with ComputeNormals on, off, or both (default both: on first)")
    p.add_argument("--no-area", action="store_true", help="skip vtkMassProperties")
    p.add_argument("-o", "--output", help="write the first variant's mesh: .vtk (legacy, binary) or .ply (binary)")
    a = p.parse_args(argv)
    side = {}
    sidecar = a.raw + ".json"
    if os.path.exists(sidecar):
        with open(sidecar) as f:
            side = json.load(f)
        if side.get("endian", "little") != "little" or side.get("offset", 0) != 0:
            p.error(f"{sidecar}: only little-endian raw files without a header offset are supported")
    a.dims = a.dims or side.get("dims")
    a.type = a.type or side.get("type")
    a.spacing = a.spacing or side.get("spacing") or [1.0, 1.0, 1.0]
    a.origin = a.origin or side.get("origin") or [0.0, 0.0, 0.0]
    if not a.dims or a.type not in DTYPES:
        p.error(f"give --dims and --type ({', '.join(sorted(DTYPES))}), or a sidecar {sidecar}")
    if a.runs < 1 or a.threads < 1:
        p.error("--runs and --threads must be at least 1")
    if a.output and not a.output.lower().endswith((".vtk", ".ply")):
        p.error(f"-o {a.output}: give a .vtk or .ply file name")
    return a


def write_mesh(poly, path):
    if path.lower().endswith(".ply"):
        w = vtk.vtkPLYWriter()
        w.SetFileTypeToBinary()
    else:
        w = vtk.vtkPolyDataWriter()
        w.SetFileTypeToBinary()
    w.SetFileName(path)
    w.SetInputData(poly)
    if not w.Write():
        sys.exit(f"cannot write {path}")


def main(argv):
    a = parse_args(argv)

    requested = a.backend
    accepted = bool(vtk.vtkSMPTools.SetBackend(requested))
    vtk.vtkSMPTools.Initialize(a.threads)
    backend = vtk.vtkSMPTools.GetBackend()
    threads = vtk.vtkSMPTools.GetEstimatedNumberOfThreads()
    if backend != requested or threads != a.threads:
        print(f"warning: asked vtkSMPTools for {requested} with {a.threads} threads, "
              f"got {backend} with {threads}", file=sys.stderr)

    t_load = time.perf_counter()
    X, Y, Z = a.dims
    data = np.memmap(a.raw, dtype=DTYPES[a.type], mode="r", shape=(Z, Y, X))
    # numpy_to_vtk(deep=False) keeps a reference to the array: VTK reads the mapping itself.
    scalars = numpy_support.numpy_to_vtk(data.reshape(-1), deep=False)
    scalars.SetName("scalars")
    img = vtk.vtkImageData()
    img.SetDimensions(X, Y, Z)
    img.SetSpacing(*a.spacing)
    img.SetOrigin(*a.origin)
    img.GetPointData().SetScalars(scalars)
    load_seconds = time.perf_counter() - t_load

    fe = vtk.vtkFlyingEdges3D()
    fe.SetInputData(img)
    fe.SetNumberOfContours(1)
    fe.SetValue(0, a.iso)
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    fe.InterpolateAttributesOff()

    variants = {"both": [True, False], "on": [True], "off": [False]}[a.normals]
    results = []
    for normals in variants:
        fe.SetComputeNormals(normals)

        def run():
            fe.Modified()
            t = time.perf_counter()
            fe.Update()
            return time.perf_counter() - t

        warmup = run()
        seconds = [run() for _ in range(a.runs)]
        out = fe.GetOutput()
        r = {
            "normals": normals,
            "seconds_median": statistics.median(seconds),
            "seconds_min": min(seconds),
            "seconds_max": max(seconds),
            "seconds": seconds,
            "warmup_seconds": warmup,
            "triangles": out.GetNumberOfPolys(),
            "points": out.GetNumberOfPoints(),
            "has_normals": out.GetPointData().GetNormals() is not None,
        }
        # A copy, so that the next variant's runs do not replace the mesh measured or written.
        mesh = vtk.vtkPolyData()
        mesh.DeepCopy(out)
        if not a.no_area:
            mp = vtk.vtkMassProperties()
            mp.SetInputData(mesh)
            mp.Update()
            r["area"] = mp.GetSurfaceArea()
        if a.output and not results:
            write_mesh(mesh, a.output)
        results.append(r)

    print(json.dumps({
        "peer": "vtk",
        "filter": "vtkFlyingEdges3D",
        "vtk_version": vtk.vtkVersion.GetVTKVersion(),
        "backend_requested": requested,
        "backend_accepted": accepted,
        "backend": backend,
        "threads_requested": a.threads,
        "threads": threads,
        "iso": a.iso,
        "runs": a.runs,
        "variants": results,
        "load_seconds": load_seconds,
        "dims": a.dims,
        "type": a.type,
        "spacing": a.spacing,
        "origin": a.origin,
        "output": a.output,
    }))


if __name__ == "__main__":
    main(sys.argv[1:])
