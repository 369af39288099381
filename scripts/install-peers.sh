#!/usr/bin/env bash
# Installs the peer tools the benchmarks compare against, outside the project, in a virtual
# environment of their own (never a dependency of any crate or of the project's Python):
#
#   scripts/install-peers.sh [VENV]          (default VENV: /work/peers-venv, or $PEERS_VENV)
#
# - tensorstore + numpy: scripts/peer-tensorstore.py, timed by scripts/bench-vs-tensorstore.sh;
# - vtk (the PyPI wheel, 9.4 or later; 9.7.2 when this was written) + numpy:
#   scripts/vtk_render_peer.py, timed by scripts/bench-render-vs-vtk.sh; scripts/vtk_iso_peer.py
#   (vtkFlyingEdges3D), timed by scripts/bench-iso-vs-vtk.sh; scripts/check-mesh-in-vtk.py;
#   with `--mapper gpu` (vtkGPUVolumeRayCastMapper) the GPU peer in
#   scripts/bench-render-gpu-vs-peers.sh;
# - pygfx (0.17 when this was written; it brings wgpu-py, which bundles wgpu-native):
#   scripts/pygfx_render_peer.py, the wgpu volume-rendering peer of `render --gpu` in the same
#   script.
#
# VTK renders offscreen without an X display: its wheel picks the OpenGL window at run time and,
# with VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow (the peer script sets it), goes to EGL, which
# Mesa provides in software on a machine without a GPU (Debian: libegl1 + libegl-mesa0; libgl1
# for the GLX fallback). The fixed-point mapper casts its rays on the CPU; OpenGL only shows the
# finished image. No vtk-osmesa wheel is needed. The Mesa packages are installed with apt-get when
# they are missing and this runs as root; otherwise it says what to install.
#
# Ends with a smoke test: a 32³ volume rendered offscreen by vtkFixedPointVolumeRayCastMapper.
set -euo pipefail

venv=${1:-${PEERS_VENV:-/work/peers-venv}}
python=${PYTHON:-python3}

missing=()
for pkg in libegl1 libegl-mesa0 libgl1; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [[ ${#missing[@]} -gt 0 ]]; then
  if [[ $(id -u) -eq 0 ]] && command -v apt-get > /dev/null; then
    echo "installing Mesa EGL for headless VTK: ${missing[*]}"
    apt-get update -q
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}"
  else
    echo "warning: missing ${missing[*]} (Mesa EGL); VTK cannot render offscreen without them:" >&2
    echo "  sudo apt-get install ${missing[*]}" >&2
  fi
fi

if [[ ! -x $venv/bin/python ]]; then
  echo "creating $venv"
  "$python" -m venv "$venv"
fi
"$venv/bin/pip" install -q numpy tensorstore 'vtk>=9.4' pygfx

VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow "$venv/bin/python" - <<'EOF'
import numpy as np
import vtk
from vtk.util import numpy_support

n = 32
z, y, x = np.mgrid[0:n, 0:n, 0:n]
vol = (((x - 15.5) ** 2 + (y - 15.5) ** 2 + (z - 15.5) ** 2) < 100).astype(np.uint8) * 200
img = vtk.vtkImageData()
img.SetDimensions(n, n, n)
img.GetPointData().SetScalars(numpy_support.numpy_to_vtk(vol.reshape(-1), deep=True))
color = vtk.vtkColorTransferFunction()
color.AddRGBPoint(0, 0, 0, 0)
color.AddRGBPoint(200, 1, 1, 1)
opacity = vtk.vtkPiecewiseFunction()
opacity.AddPoint(0, 0)
opacity.AddPoint(200, 1)
prop = vtk.vtkVolumeProperty()
prop.SetColor(color)
prop.SetScalarOpacity(opacity)
mapper = vtk.vtkFixedPointVolumeRayCastMapper()
mapper.SetInputData(img)
volume = vtk.vtkVolume()
volume.SetMapper(mapper)
volume.SetProperty(prop)
ren = vtk.vtkRenderer()
ren.AddVolume(volume)
win = vtk.vtkRenderWindow()
win.SetOffScreenRendering(1)
win.SetSize(64, 64)
win.AddRenderer(ren)
ren.ResetCamera()
win.Render()
grab = vtk.vtkWindowToImageFilter()
grab.SetInput(win)
grab.Update()
px = numpy_support.vtk_to_numpy(grab.GetOutput().GetPointData().GetScalars())
assert px.max() > 100, "VTK rendered an empty image"
print(f"vtk {vtk.vtkVersion.GetVTKVersion()}: offscreen rendering works ({win.GetClassName()})")
EOF
"$venv/bin/python" -c 'from importlib.metadata import version as v; print("tensorstore", v("tensorstore"), "numpy", v("numpy"), "vtk", v("vtk"), "pygfx", v("pygfx"))'
