#!/usr/bin/env python3
"""Peer renderer for benchmarks: pygfx's wgpu volume rendering (MIP, `VolumeMipMaterial`) on a raw
volume, with the camera and transfer function of `brickvol render --mode mip`.

    /work/peers-venv/bin/python scripts/pygfx_render_peer.py RAW --tf TF.json [--size 512x512]
        [--azimuth 0] [--elevation 0] [--zoom 1] [--fov 30] [--backend vulkan|gl] [--runs 5]
        [--float pygfx.pfm]

pygfx (and wgpu-py, which bundles wgpu-native) is a peer installed beside the project
(scripts/install-peers.sh), never a dependency of it. It renders to an offscreen canvas on the
adapter wgpu-native picks for the backend: Mesa's lavapipe for Vulkan on a machine without a GPU,
llvmpipe through EGL for GL.

Input: a raw little-endian volume, x fastest, with the `RAW.json` sidecar `brickvol gen` writes
(dims, type, spacing, origin). The volume is uploaded once as an r16sint/r32float 3D texture.

What matches `brickvol render --mode mip`: the camera of `Camera::orbit` (the same code as
scripts/vtk_render_peer.py), the transfer function's colour and opacity at the largest value along
the ray, premultiplied, over black (pygfx maps the value through a 1D colour map texture of 256
entries sampled from our transfer function over `clim` = its first and last control points;
ours evaluates the function exactly). What does not: pygfx chooses its own steps along the ray
(about one per voxel) and has no early termination or empty-space skipping for MIP.

Renders one warm-up frame (pipeline compilation, the volume upload) and then `--runs` timed
frames, each `canvas.draw()`: the render and the read-back of the image, as our `--gpu` frames.
Prints one JSON object.
"""

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from vtk_render_peer import DTYPES, orbit, size  # noqa: E402  (camera and argument helpers)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("raw")
    p.add_argument("--tf", required=True)
    p.add_argument("--size", type=size, default=[512, 512])
    p.add_argument("--azimuth", type=float, default=0.0)
    p.add_argument("--elevation", type=float, default=0.0)
    p.add_argument("--zoom", type=float, default=1.0)
    p.add_argument("--fov", type=float, default=30.0)
    p.add_argument("--backend", choices=["vulkan", "gl"], default="vulkan")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--float", dest="pfm")
    a = p.parse_args(argv)
    with open(a.raw + ".json") as f:
        side = json.load(f)
    a.dims, a.type = side["dims"], side["type"]
    a.spacing = side.get("spacing") or [1.0, 1.0, 1.0]
    a.origin = side.get("origin") or [0.0, 0.0, 0.0]
    if a.type not in DTYPES or a.runs < 1:
        p.error("unsupported voxel type or --runs < 1")
    return a


def colormap(tf_path):
    """Our transfer function sampled at 256 values over its control points' range, premultiplied
    by opacity (pygfx's MIP shows the map's colour; ours is rgb·a over black)."""
    with open(tf_path) as f:
        pts = np.asarray(json.load(f)["points"], float)
    lo, hi = pts[0, 0], pts[-1, 0]
    xs = np.linspace(lo, hi, 256)
    rgba = np.stack([np.interp(xs, pts[:, 0], pts[:, k]) for k in range(1, 5)], axis=1)
    out = np.empty((256, 4), np.float32)
    out[:, :3] = rgba[:, :3] * rgba[:, 3:4]
    out[:, 3] = 1.0
    return out, (lo, hi)


def main(argv):
    a = parse_args(argv)
    os.environ.setdefault("WGPU_BACKEND_TYPE", {"vulkan": "Vulkan", "gl": "OpenGL"}[a.backend])
    import pygfx as gfx
    import wgpu
    from rendercanvas.offscreen import RenderCanvas

    X, Y, Z = a.dims
    data = np.fromfile(a.raw, dtype=DTYPES[a.type]).reshape(Z, Y, X)
    if data.dtype != np.int16:
        data = data.astype(np.float32)
    w, h = a.size
    canvas = RenderCanvas(size=(w, h), pixel_ratio=1)
    renderer = gfx.renderers.WgpuRenderer(canvas, pixel_ratio=1)
    scene = gfx.Scene()
    scene.add(gfx.Background.from_color("#000000"))
    cmap, clim = colormap(a.tf)
    tex = gfx.Texture(data, dim=3)
    mat = gfx.VolumeMipMaterial(clim=clim, map=gfx.TextureMap(gfx.Texture(cmap, dim=1)))
    vol = gfx.Volume(gfx.Geometry(grid=tex), mat)
    vol.local.scale = tuple(a.spacing)
    vol.local.position = tuple(a.origin)
    scene.add(vol)

    lo = np.asarray(a.origin, float)
    hi = lo + np.asarray(a.spacing, float) * (np.asarray(a.dims, float) - 1)
    eye, center, radius, dist = orbit(lo, hi, a.azimuth, a.elevation, a.zoom, a.fov, w, h)
    cam = gfx.PerspectiveCamera(a.fov, w / h, depth_range=(max(dist - 1.01 * radius, 1e-3 * dist), dist + 1.01 * radius))
    cam.local.position = tuple(eye)
    cam.world.reference_up = (0, 0, 1)
    cam.look_at(tuple(center))

    canvas.request_draw(lambda: renderer.render(scene, cam))

    def frame():
        t = time.perf_counter()
        img = np.asarray(canvas.draw())
        return time.perf_counter() - t, img

    warm, _ = frame()
    seconds = []
    img = None
    for _ in range(a.runs):
        s, img = frame()
        seconds.append(s)
    if a.pfm:
        rgb = img[::-1, :, :3].astype("<f4") / 255.0  # PFM rows bottom-up
        with open(a.pfm, "wb") as f:
            f.write(f"PF\n{img.shape[1]} {img.shape[0]}\n-1.0\n".encode())
            f.write(rgb.astype("<f4").tobytes())
    adapter = renderer.device.adapter.summary
    print(json.dumps({
        "peer": "pygfx",
        "pygfx_version": gfx.__version__,
        "wgpu_version": wgpu.__version__,
        "adapter": adapter,
        "mode": "mip",
        "seconds_median": statistics.median(seconds),
        "seconds_min": min(seconds),
        "seconds": seconds,
        "warmup_seconds": warm,
        "size": [w, h],
        "dims": a.dims,
        "type": a.type,
        "float": a.pfm,
    }))


if __name__ == "__main__":
    main(sys.argv[1:])
