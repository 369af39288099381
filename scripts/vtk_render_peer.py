#!/usr/bin/env python3
"""Peer renderer for benchmarks: VTK's vtkFixedPointVolumeRayCastMapper (or, with `--mapper gpu`,
vtkGPUVolumeRayCastMapper) on a raw volume, with the camera, transfer function and step of
`brickvol render`.

    /work/peers-venv/bin/python scripts/vtk_render_peer.py RAW [--dims X,Y,Z] [--type i16]
        [--spacing SX,SY,SZ] [--origin OX,OY,OZ] --tf TF.json [--size 512x512] [--step 0.5]
        [--mode dvr|mip] [--shade] [--azimuth 0] [--elevation 0] [--zoom 1] [--fov 30]
        [--threads 2] [--runs 5] [--mapper fixed|gpu] [-o vtk.png] [--float vtk.pfm]

VTK is a peer installed beside the project (scripts/install-peers.sh), never a dependency of it.
It renders offscreen through EGL (Mesa's software rasteriser on a machine without a GPU; the
fixed-point mapper casts its rays on the CPU and OpenGL only shows the finished image; the GPU
mapper casts them in a fragment shader, on llvmpipe where there is no GPU: the peer of
`brickvol render --gpu` on wgpu's GL backend).

Input: a raw little-endian volume, x fastest (as `brickvol gen` writes it). Dims, type, spacing
and origin come from the options or else from the `RAW.json` sidecar `brickvol gen` writes beside
it. The data are memory-mapped with numpy and handed to vtkImageData without a copy.

What matches `brickvol render` (crates/render):
  * camera: `Camera::orbit` — eye on the bounding sphere (radius half the diagonal of the box of
    voxel centres) seen at the shorter side's half-angle of a perspective `fov` (vertical), distance
    divided by `zoom`; azimuth about +z with 0 looking from −y, elevation towards +z, up +z; the
    clipping range spans the sphere.
  * transfer function: our JSON (`{"points": [[value, r, g, b, a], ...]}`, piecewise linear over
    data values, clamped to the end points outside), with our opacities per one voxel of the
    smallest spacing: ScalarOpacityUnitDistance = min spacing, and the mapper corrects
    1 − (1 − a)^(sample distance / unit distance) as we do.
  * step: SampleDistance = step × min spacing (world units along the ray), auto-adjust off;
    ImageSampleDistance 1 (one ray per pixel), auto-adjust off; trilinear interpolation.
  * shading (`--shade`): Blinn–Phong ambient 0.3, diffuse 0.7, specular 0.2, power 32 from one
    headlight of white ambient, diffuse and specular colour, two-sided. VTK lights with the
    camera's view direction for every ray (we use each ray's own direction), from per-voxel
    quantized normals, and gives a zero-gradient voxel the ambient term only (we keep its colour).
  * MIP (`--mode mip`): the largest sample mapped by the transfer function, premultiplied by its
    (uncorrected) opacity, over black.
  * black background; early ray termination at VTK's default.

Renders one warm-up frame (it also computes the mapper's gradients and min-max volume) and then
`--runs` timed frames, each a full `vtkRenderWindow.Render()` (ray casting plus the blit), and
prints one JSON object. The last frame is read back from the framebuffer (8 bits a channel) and
written as PNG (rows top-down, as ours) and, with `--float`, as PFM (rows bottom-up, `PF`, `-1.0`
for little-endian, f32 RGB in [0, 1]) to compare against our float output.
"""

import argparse
import json
import math
import os
import statistics
import sys
import time

# Headless: go straight to EGL instead of trying an X display first (VTK 9.4+ falls back to EGL
# and then OSMesa by itself, with a warning).
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import numpy as np  # noqa: E402
import vtk  # noqa: E402
from vtk.util import numpy_support  # noqa: E402

DTYPES = {"u8": "<u1", "u16": "<u2", "i16": "<i2", "f32": "<f4"}


def triple(text, kind):
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected three comma-separated numbers")
    return [kind(p) for p in parts]


def size(text):
    w, _, h = text.lower().partition("x")
    return [int(w), int(h)]


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("raw", help="raw little-endian volume, x fastest")
    p.add_argument("--dims", type=lambda s: triple(s, int), help="X,Y,Z (default: RAW.json)")
    p.add_argument("--type", choices=sorted(DTYPES), help="voxel type (default: RAW.json)")
    p.add_argument("--spacing", type=lambda s: triple(s, float), help="SX,SY,SZ (default: RAW.json or 1,1,1)")
    p.add_argument("--origin", type=lambda s: triple(s, float), help="OX,OY,OZ (default: RAW.json or 0,0,0)")
    p.add_argument("--tf", required=True, help='transfer function JSON {"points": [[v, r, g, b, a], ...]}')
    p.add_argument("--size", type=size, default=[512, 512], help="WxH (default 512x512)")
    p.add_argument("--step", type=float, default=0.5, help="ray step in voxels of the smallest spacing (default 0.5)")
    p.add_argument("--mode", choices=["dvr", "mip"], default="dvr")
    p.add_argument("--shade", action="store_true", help="Blinn–Phong headlight shading (off by default)")
    p.add_argument("--azimuth", type=float, default=0.0)
    p.add_argument("--elevation", type=float, default=0.0)
    p.add_argument("--zoom", type=float, default=1.0)
    p.add_argument("--fov", type=float, default=30.0, help="vertical field of view, degrees")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--runs", type=int, default=5, help="timed frames after one warm-up frame")
    p.add_argument("--mapper", choices=["fixed", "gpu"], default="fixed",
                   help="vtkFixedPointVolumeRayCastMapper (CPU) or vtkGPUVolumeRayCastMapper (OpenGL)")
    p.add_argument("-o", "--output", help="PNG of the last frame")
    p.add_argument("--float", dest="pfm", help="PFM (float RGB, rows bottom-up) of the last frame")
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
    if a.runs < 1 or a.threads < 1 or a.step <= 0:
        p.error("--runs and --threads must be at least 1 and --step positive")
    return a


def orbit(bounds_lo, bounds_hi, azimuth, elevation, zoom, fov_y, w, h):
    """Our `Camera::orbit` for a perspective camera: (eye, centre)."""
    lo, hi = np.asarray(bounds_lo, float), np.asarray(bounds_hi, float)
    center = (lo + hi) * 0.5
    radius = max(np.linalg.norm(hi - lo) * 0.5, math.sqrt(np.finfo(np.float32).tiny))
    az, el = math.radians(azimuth), math.radians(elevation)
    back = np.array([math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)])
    aspect_min = min(min(w, h) / max(h, 1), 1.0)
    half = math.atan(math.tan(math.radians(fov_y) * 0.5) * aspect_min)
    dist = radius / max(math.sin(half), 1e-6) / zoom
    return center + back * dist, center, radius, dist


def load_tf(path):
    with open(path) as f:
        pts = json.load(f)["points"]
    if not pts:
        sys.exit(f"{path}: no control points")
    color = vtk.vtkColorTransferFunction()
    opacity = vtk.vtkPiecewiseFunction()
    last = None
    for v, r, g, b, a in pts:
        v = float(v)
        if last is not None and v <= last:
            # A step (two points at one value): VTK keeps one point per value, so move the later
            # one up by the smallest amount; ours is right-continuous there too.
            v = float(np.nextafter(last, np.inf))
        color.AddRGBPoint(v, r, g, b)
        opacity.AddPoint(v, a)
        last = v
    color.ClampingOn()
    opacity.ClampingOn()
    return color, opacity


def main(argv):
    a = parse_args(argv)
    t_load = time.perf_counter()
    X, Y, Z = a.dims
    data = np.memmap(a.raw, dtype=DTYPES[a.type], mode="r", shape=(Z, Y, X))
    flat = data.reshape(-1)
    scalars = numpy_support.numpy_to_vtk(flat, deep=False)
    scalars.SetName("scalars")
    img = vtk.vtkImageData()
    img.SetDimensions(X, Y, Z)
    img.SetSpacing(*a.spacing)
    img.SetOrigin(*a.origin)
    img.GetPointData().SetScalars(scalars)
    load_seconds = time.perf_counter() - t_load

    min_spacing = min(a.spacing)
    color, opacity = load_tf(a.tf)
    prop = vtk.vtkVolumeProperty()
    prop.SetColor(color)
    prop.SetScalarOpacity(opacity)
    prop.SetScalarOpacityUnitDistance(min_spacing)
    prop.SetInterpolationTypeToLinear()
    prop.SetAmbient(0.3)
    prop.SetDiffuse(0.7)
    prop.SetSpecular(0.2)
    prop.SetSpecularPower(32.0)
    if a.shade and a.mode == "dvr":
        prop.ShadeOn()
    else:
        prop.ShadeOff()

    if a.mapper == "gpu":
        mapper = vtk.vtkGPUVolumeRayCastMapper()
        mapper.SetInputData(img)
        mapper.AutoAdjustSampleDistancesOff()
        mapper.LockSampleDistanceToInputSpacingOff()
        mapper.SetSampleDistance(a.step * min_spacing)
        mapper.SetImageSampleDistance(1.0)
    else:
        mapper = vtk.vtkFixedPointVolumeRayCastMapper()
        mapper.SetInputData(img)
        mapper.SetNumberOfThreads(a.threads)
        mapper.AutoAdjustSampleDistancesOff()
        mapper.LockSampleDistanceToInputSpacingOff()
        mapper.SetSampleDistance(a.step * min_spacing)
        mapper.SetInteractiveSampleDistance(a.step * min_spacing)
        mapper.SetImageSampleDistance(1.0)
        mapper.SetMinimumImageSampleDistance(1.0)
        mapper.SetMaximumImageSampleDistance(1.0)
    if a.mode == "mip":
        mapper.SetBlendModeToMaximumIntensity()
    else:
        mapper.SetBlendModeToComposite()

    volume = vtk.vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(prop)

    w, h = a.size
    ren = vtk.vtkRenderer()
    ren.SetBackground(0.0, 0.0, 0.0)
    ren.AddVolume(volume)
    # Our headlight: white ambient, diffuse and specular (VTK's automatic light has a black
    # ambient colour, which would drop the ambient term).
    ren.AutomaticLightCreationOff()
    light = vtk.vtkLight()
    light.SetLightTypeToHeadlight()
    light.SetAmbientColor(1.0, 1.0, 1.0)
    light.SetDiffuseColor(1.0, 1.0, 1.0)
    light.SetSpecularColor(1.0, 1.0, 1.0)
    light.SetIntensity(1.0)
    ren.AddLight(light)
    ren.TwoSidedLightingOn()

    lo = np.asarray(a.origin, float)
    hi = lo + np.asarray(a.spacing, float) * (np.asarray(a.dims, float) - 1)
    eye, center, radius, dist = orbit(lo, hi, a.azimuth, a.elevation, a.zoom, a.fov, w, h)
    cam = ren.GetActiveCamera()
    cam.SetPosition(*eye)
    cam.SetFocalPoint(*center)
    cam.SetViewUp(0.0, 0.0, 1.0)
    cam.SetViewAngle(a.fov)
    cam.UseHorizontalViewAngleOff()
    cam.ParallelProjectionOff()
    cam.SetClippingRange(max(dist - 1.01 * radius, 1e-3 * dist), dist + 1.01 * radius)

    win = vtk.vtkRenderWindow()
    win.SetOffScreenRendering(1)
    win.SetMultiSamples(0)
    win.SetSize(w, h)
    win.AddRenderer(ren)
    # Keep VTK from lowering the quality to reach a frame rate.
    win.SetDesiredUpdateRate(0.0001)

    def frame():
        # The camera is set again so that nothing (a reset) moves it between frames.
        cam.SetClippingRange(max(dist - 1.01 * radius, 1e-3 * dist), dist + 1.01 * radius)
        t = time.perf_counter()
        win.Render()
        if a.mapper == "gpu":
            # The GPU mapper's draw calls return before the frame is drawn: wait for it.
            win.WaitForCompletion()
        return time.perf_counter() - t, mapper.GetTimeToDraw()

    warm, warm_mapper = frame()
    seconds, mapper_seconds = [], []
    for _ in range(a.runs):
        s, m = frame()
        seconds.append(s)
        mapper_seconds.append(m)

    grab = vtk.vtkWindowToImageFilter()
    grab.SetInput(win)
    grab.SetInputBufferTypeToRGB()
    grab.ReadFrontBufferOff()
    grab.ShouldRerenderOff()
    grab.Update()
    out = grab.GetOutput()
    gw, gh, _ = out.GetDimensions()
    rgb = numpy_support.vtk_to_numpy(out.GetPointData().GetScalars()).reshape(gh, gw, 3)  # bottom-up
    if a.output:
        writer = vtk.vtkPNGWriter()  # writes VTK's bottom-up rows top-down, as our PNG
        writer.SetFileName(a.output)
        writer.SetInputData(out)
        writer.Write()
    if a.pfm:
        with open(a.pfm, "wb") as f:
            f.write(f"PF\n{gw} {gh}\n-1.0\n".encode())
            f.write((rgb.astype("<f4") / 255.0).astype("<f4").tobytes())

    print(json.dumps({
        "peer": "vtk",
        "vtk_version": vtk.vtkVersion.GetVTKVersion(),
        "mapper": mapper.GetClassName(),
        "render_window": win.GetClassName(),
        "mode": a.mode,
        "shade": bool(a.shade and a.mode == "dvr"),
        "seconds_median": statistics.median(seconds),
        "seconds_min": min(seconds),
        "seconds": seconds,
        "mapper_seconds": mapper_seconds,
        "warmup_seconds": warm,
        "warmup_mapper_seconds": warm_mapper,
        "load_seconds": load_seconds,
        "size": [w, h],
        "threads": mapper.GetNumberOfThreads() if a.mapper == "fixed" else None,
        "sample_distance": mapper.GetSampleDistance(),
        "scalar_opacity_unit_distance": prop.GetScalarOpacityUnitDistance(),
        "dims": a.dims,
        "type": a.type,
        "spacing": a.spacing,
        "origin": a.origin,
        "eye": eye.tolist(),
        "focal_point": center.tolist(),
        "view_angle": a.fov,
        "output": a.output,
        "float": a.pfm,
    }))


if __name__ == "__main__":
    main(sys.argv[1:])
