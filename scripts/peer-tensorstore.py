#!/usr/bin/env python3
"""Peer benchmark: tensorstore writes the same raw volume as a multiscale pyramid.

Run it only from the peers virtual environment, never from the system Python, and never add
tensorstore to the project's dependencies:

    python3 -m venv /work/peers-venv && /work/peers-venv/bin/pip install tensorstore numpy
    /work/peers-venv/bin/python scripts/peer-tensorstore.py out/bench/ct-phantom-512x512x1871.raw \
        -o out/bench/peer-ts [--levels 6] [--codec blosc-lz4|gzip1] [--json]

What it does, to be comparable with `brickvol build` (which it is timed against by
`scripts/bench-vs-tensorstore.sh`):
- reads the raw file through a numpy memmap (dims, type and endianness from its `NAME.raw.json`
  sidecar, the one `brickvol gen` writes), so with the file in the page cache both tools start from
  the same mapped bytes;
- level 0: a zarr (v2) array of 64³ chunks, compressed with blosc lz4 (clevel 5, byte shuffle: the
  same byte shuffle + LZ4 brickvol uses), or zlib/gzip level 1 with `--codec gzip1`;
- level l ≥ 1: tensorstore's `downsample` driver (factors 2,2,2, method "mean") over the level l−1
  array just written, copied into a new zarr array of 64³ chunks with the same codec. Odd sizes
  average the children that exist, as brickvol does. By default as many levels as brickvol makes
  with 64³ bricks (down to one chunk along the longest axis);
- prints the wall time of the whole pyramid (level 0 + every coarse level, data written and
  flushed), MB/s of input, the bytes written and the peak RSS.
It does no apron, no per-brick min/max, error bounds or histograms: brickvol does all of those.
"""

import argparse
import json
import os
import resource
import shutil
import sys
import time

if not sys.prefix.startswith("/work/peers-venv"):
    sys.exit(
        "peer-tensorstore.py runs only from the peers venv: "
        "/work/peers-venv/bin/python scripts/peer-tensorstore.py ..."
    )

import numpy as np  # noqa: E402
import tensorstore as ts  # noqa: E402

DTYPES = {"u8": "uint8", "u16": "uint16", "i16": "int16", "f32": "float32"}


def compressor(codec):
    if codec == "blosc-lz4":
        return {"id": "blosc", "cname": "lz4", "clevel": 5, "shuffle": 1}
    if codec == "gzip1":
        return {"id": "zlib", "level": 1}
    raise SystemExit(f"unknown codec {codec}")


def zarr_spec(path, shape, dtype, codec):
    return {
        "driver": "zarr",
        "kvstore": {"driver": "file", "path": path},
        "metadata": {
            "shape": list(shape),
            "chunks": [64, 64, 64],
            "dtype": np.dtype(dtype).str,
            "compressor": compressor(codec),
            "order": "C",
            "fill_value": 0,
        },
        "create": True,
        "delete_existing": True,
    }


def levels_like_brickvol(shape, brick=64):
    """Levels down to one brick along every axis (brickvol's default)."""
    n, s = 1, list(shape)
    while max(s) > brick:
        s = [(d + 1) // 2 for d in s]
        n += 1
    return n


def du(path):
    total = 0
    for root, _, files in os.walk(path):
        for f in files:
            total += os.path.getsize(os.path.join(root, f))
    return total


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("raw")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--levels", type=int, default=None)
    ap.add_argument("--codec", default="blosc-lz4", choices=["blosc-lz4", "gzip1"])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    with open(a.raw + ".json") as f:
        side = json.load(f)
    nx, ny, nz = side["dims"]
    dtype = np.dtype(DTYPES[side["type"]])
    dtype = dtype.newbyteorder("<" if side.get("endian", "little") == "little" else ">")
    data = np.memmap(a.raw, dtype=dtype, mode="r", offset=side.get("offset", 0), shape=(nz, ny, nx))
    shape = (nz, ny, nx)
    levels = a.levels or levels_like_brickvol(shape)
    if os.path.exists(a.output):
        shutil.rmtree(a.output)
    os.makedirs(a.output)
    ctx = ts.Context({"cache_pool": {"total_bytes_limit": 0}})

    t0 = time.perf_counter()
    prev = None
    for level in range(levels):
        path = os.path.join(a.output, f"l{level}.zarr")
        if level == 0:
            dst = ts.open(zarr_spec(path, shape, dtype.newbyteorder("="), a.codec), context=ctx).result()
            dst.write(data).result()
        else:
            src = ts.open(
                {
                    "driver": "downsample",
                    "downsample_factors": [2, 2, 2],
                    "downsample_method": "mean",
                    "base": {"driver": "zarr", "kvstore": {"driver": "file", "path": prev}},
                },
                context=ctx,
            ).result()
            dst = ts.open(zarr_spec(path, src.shape, dtype.newbyteorder("="), a.codec), context=ctx).result()
            dst.write(src).result()
        prev = path
    seconds = time.perf_counter() - t0

    input_bytes = nx * ny * nz * dtype.itemsize
    report = {
        "tool": "tensorstore",
        "codec": a.codec,
        "levels": levels,
        "seconds": seconds,
        "input_bytes": input_bytes,
        "mb_per_s": input_bytes / 1e6 / seconds,
        "store_bytes": du(a.output),
        "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    }
    if a.json:
        print(json.dumps(report))
    else:
        print(
            f"tensorstore ({a.codec}, {levels} levels): {seconds:.2f} s, {report['mb_per_s']:.0f} MB/s, "
            f"{report['store_bytes'] / 1e6:.1f} MB written, peak RSS {report['peak_rss_bytes'] >> 20} MiB"
        )


if __name__ == "__main__":
    main()
