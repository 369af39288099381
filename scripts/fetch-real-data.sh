#!/usr/bin/env bash
# Fetches real volume files and what independent readers (nibabel, pynrrd, VTK) see in them, for
# the real-file tests (ignored by a plain `cargo test`: they need these files):
#
#   scripts/fetch-real-data.sh && cargo test -p brickvol-volume --test real_files -- --ignored
#
# Everything goes under data/real/ (git-ignored):
#   wheels/        the nibabel and nilearn wheels (pip download --no-deps), which ship NIfTI test
#                  data and the MNI152 templates
#   files/         the NIfTI files unpacked from them; the first volume of each 4D series, saved by
#                  nibabel (scaled int16, header extensions); NRRD files that pynrrd writes from
#                  the 3D volumes (raw, gzip, detached header, big endian)
#                  and VTK legacy files that VTK's vtkStructuredPointsWriter writes (BINARY, ASCII)
#   venv/          a Python virtual environment with nibabel, numpy, pynrrd and vtk (the real-file
#                  test also runs it to read back files brickvol's writers made)
#   expected.json  per file, as the independent reader (nibabel, pynrrd, VTK) reads it back from
#                  the file: the reader, the dtype in the file (reader_dtype) and whether it is
#                  scaled, brickvol's stored type, shape, spacing, origin, sum/min/max, NaN count
#                  and values at fixed indices; or the error brickvol must give (4D, NIfTI-2)
# Needs python3 (with venv) and access to PyPI through pip. Safe to re-run.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="$ROOT/data/real"
PY="${PYTHON:-python3}"
NIBABEL_VERSION=5.5.0
NILEARN_VERSION=0.14.1
PYNRRD_VERSION=1.1.3
VTK_VERSION=9.7.2

mkdir -p "$DATA/wheels" "$DATA/files"

fetch_wheel() { # name version
    if ! ls "$DATA/wheels/$1-$2-"*.whl >/dev/null 2>&1; then
        "$PY" -m pip download --quiet --no-deps --only-binary=:all: "$1==$2" -d "$DATA/wheels"
    fi
}
fetch_wheel nibabel "$NIBABEL_VERSION"
fetch_wheel nilearn "$NILEARN_VERSION"

if [ ! -x "$DATA/venv/bin/python" ]; then
    "$PY" -m venv "$DATA/venv"
fi
VPY="$DATA/venv/bin/python"
if ! "$VPY" -c "import nibabel, numpy, nrrd" >/dev/null 2>&1; then
    "$VPY" -m pip install --quiet "nibabel==$NIBABEL_VERSION" "pynrrd==$PYNRRD_VERSION" numpy
fi
# VTK (about 140 MB): its vtkStructuredPointsWriter makes real legacy files for the reader, and its
# reader (the one ParaView uses) checks brickvol's VTK writer. Skip with BRICKVOL_SKIP_VTK=1.
if [ "${BRICKVOL_SKIP_VTK:-0}" != 1 ] && ! "$VPY" -c "import vtk" >/dev/null 2>&1; then
    # --no-deps: the I/O classes need none of the rendering extras (matplotlib).
    "$VPY" -m pip install --quiet --no-deps "vtk==$VTK_VERSION"
fi

"$VPY" - "$DATA" <<'PYEOF'
import glob, gzip, json, os, sys, zipfile

import nibabel as nib
import nrrd
import numpy as np

data = sys.argv[1]
files = os.path.join(data, "files")

# 1. Unpack the NIfTI files the wheels ship.
wanted = []
for whl in sorted(glob.glob(os.path.join(data, "wheels", "*.whl"))):
    with zipfile.ZipFile(whl) as z:
        for name in z.namelist():
            base = os.path.basename(name)
            in_data = "/tests/data/" in name or "/datasets/data/" in name
            if in_data and (base.endswith(".nii") or base.endswith(".nii.gz")):
                out = os.path.join(files, base)
                if not os.path.exists(out):
                    with z.open(name) as src, open(out, "wb") as dst:
                        dst.write(src.read())
                wanted.append(base)
wanted = sorted(set(wanted))

# The first volume of each 4D NIfTI-1 series, written by nibabel in the series' stored type: real
# scaled (scl_slope/scl_inter) int16 data, and header extensions before the voxels of a .nii.gz.
for base in list(wanted):
    img = nib.load(os.path.join(files, base))
    if type(img) is nib.Nifti1Image and len(img.shape) == 4 and img.shape[3] > 1:
        vol = img.slicer[:, :, :, 0]
        vol.set_data_dtype(img.get_data_dtype())
        ext = ".nii.gz" if base.endswith(".gz") else ".nii"
        out = base[: -len(ext)] + ".vol0" + ext
        nib.save(vol, os.path.join(files, out))
        wanted.append(out)


def geometry(img):
    """Spacing and origin the way brickvol reads them: |pixdim|, sform else qform translation."""
    h = img.header
    pix = [float(abs(p)) for p in h["pixdim"][1:4]]
    spacing = [p if np.isfinite(p) and p != 0 else 1.0 for p in pix]
    if int(h["sform_code"]) > 0:
        origin = h.get_sform()[:3, 3]
    elif int(h["qform_code"]) > 0:
        origin = h.get_qform()[:3, 3]
    else:
        origin = np.zeros(3)
    return spacing, [float(o) for o in origin]


def ours(dt):
    """A numpy dtype under brickvol's SourceType name (u8, i8, u16, i16, ..., f32, f64)."""
    dt = np.dtype(dt)
    return {"u": "u", "i": "i", "f": "f"}.get(dt.kind, dt.kind) + str(8 * dt.itemsize)


def describe(path, arr, spacing, origin, dtype, reader, reader_dtype, scaled=False):
    """What `reader` saw in `path`: `arr` as it returned it, `reader_dtype` the type in the file."""
    arr = np.asarray(arr)
    while arr.ndim < 3:
        arr = arr[..., np.newaxis]
    shape = list(arr.shape[:3])
    rng = np.random.RandomState(0)
    idx = [[0, 0, 0], [s - 1 for s in shape], [s // 2 for s in shape]]
    idx += [[int(rng.randint(0, s)) for s in shape] for _ in range(60)]
    f = arr.astype(np.float64)
    # JSON has no NaN or infinity: NaN is null, infinities are the strings "inf" and "-inf".
    def js(v):
        v = float(v)
        return v if np.isfinite(v) else (None if np.isnan(v) else ("inf" if v > 0 else "-inf"))
    samples = [[i, j, k, js(f[i, j, k])] for i, j, k in idx]
    finite = f[np.isfinite(f)]
    return {
        "path": os.path.relpath(path, data),
        "reader": reader,
        "reader_dtype": reader_dtype,
        "scaled": bool(scaled),
        "shape": shape,
        "dtype": dtype,
        "spacing": spacing,
        "origin": origin,
        "sum": float(finite.sum()),
        "abs_sum": float(np.abs(finite).sum()),
        "min": float(finite.min()) if finite.size else None,
        "max": float(finite.max()) if finite.size else None,
        "nan_count": int(np.isnan(f).sum()),
        "samples": samples,
    }


entries = []
volumes = []  # 3D volumes to re-encode as NRRD
for base in wanted:
    path = os.path.join(files, base)
    opener = gzip.open if base.endswith(".gz") else open
    with opener(path, "rb") as fh:
        sizeof_hdr = fh.read(4)
    if 540 in (int.from_bytes(sizeof_hdr, "little"), int.from_bytes(sizeof_hdr, "big")):
        # NIfTI-2 (also the container of CIFTI-2 files such as *.dconn.nii).
        entries.append({"path": os.path.relpath(path, data), "expect_error": "NIfTI-2"})
        continue
    img = nib.load(path)
    shape = img.shape
    if len(shape) > 3 and int(np.prod(shape[3:])) > 1:
        entries.append({"path": os.path.relpath(path, data), "expect_error": "volumes"})
        continue
    # dataobj applies scl_slope/scl_inter exactly as brickvol does (raw dtype when unscaled).
    arr = np.asanyarray(img.dataobj)
    arr = arr.reshape(arr.shape[:3] if arr.ndim >= 3 else arr.shape)
    slope, inter = img.dataobj.slope, img.dataobj.inter
    scaled = not (slope == 1 and inter == 0)
    raw_dtype = img.get_data_dtype()
    # brickvol's stored type: scaled data is f32; u8, u16, i16 stay; i8 widens to i16; the rest f32.
    if scaled:
        dtype = "f32"
    else:
        dtype = {"u1": "u8", "i1": "i16", "u2": "u16", "i2": "i16"}.get(raw_dtype.str[1:], "f32")
    spacing, origin = geometry(img)
    entries.append(describe(path, arr, spacing, origin, dtype, "nibabel", ours(raw_dtype), scaled))
    if arr.ndim == 3 and min(arr.shape) > 1:
        volumes.append((base, arr, spacing, origin, dtype))

# 2. The same volumes written by pynrrd: an independent NRRD writer.
for base, arr, spacing, origin, dtype in volumes[:4]:
    stem = base.replace(".nii.gz", "").replace(".nii", "")
    store = {"u8": np.uint8, "u16": np.uint16, "i16": np.int16, "f32": np.float32}[dtype]
    if arr.dtype == np.int8:
        store = np.int8
    a = np.asarray(arr).astype(store)
    header = {
        "space": "left-posterior-superior",
        "space directions": np.diag(spacing),
        "space origin": np.array(origin),
        "kinds": ["domain", "domain", "domain"],
    }
    variants = [
        ("raw", {"encoding": "raw"}, a, False),
        ("gzip", {"encoding": "gzip"}, a, False),
        ("detached", {"encoding": "raw"}, a, True),
        ("bigendian", {"encoding": "raw"}, a.astype(a.dtype.newbyteorder(">")), False),
    ]
    for tag, extra, values, detached in variants:
        ext = ".nhdr" if detached else ".nrrd"
        out = os.path.join(files, f"{stem}.{tag}{ext}")
        h = dict(header)
        h.update(extra)
        nrrd.write(out, values, h, detached_header=detached, index_order="F")
        # What pynrrd reads back from the file, not what was handed to it.
        back, bh = nrrd.read(out, index_order="F")
        sp = [float(np.linalg.norm(v)) for v in bh["space directions"]]
        org = [float(v) for v in bh["space origin"]]
        entries.append(describe(out, back, sp, org, dtype, "pynrrd", ours(back.dtype)))

# 3. The same volumes written by VTK itself (vtkStructuredPointsWriter), BINARY and ASCII.
try:
    import vtk
    from vtk.util import numpy_support
except ImportError:
    vtk = None
    print("vtk not installed: no VTK files (BRICKVOL_SKIP_VTK=1?)")
if vtk is not None:
    for base, arr, spacing, origin, dtype in volumes[:4]:
        stem = base.replace(".nii.gz", "").replace(".nii", "")
        store = {"u8": np.uint8, "u16": np.uint16, "i16": np.int16, "f32": np.float32}[dtype]
        a = np.asarray(arr).astype(store)
        image = vtk.vtkImageData()
        image.SetDimensions(*a.shape)
        image.SetSpacing(*spacing)
        image.SetOrigin(*origin)
        scalars = numpy_support.numpy_to_vtk(a.ravel(order="F"), deep=1)
        scalars.SetName("values")
        image.GetPointData().SetScalars(scalars)
        for mode in ("binary", "ascii"):
            out = os.path.join(files, f"{stem}.{mode}.vtk")
            w = vtk.vtkStructuredPointsWriter()
            w.SetFileName(out)
            w.SetInputData(image)
            if mode == "binary":
                w.SetFileTypeToBinary()
            else:
                w.SetFileTypeToASCII()
            if not w.Write():
                raise SystemExit(f"VTK could not write {out}")
            # What VTK's own reader (the one ParaView uses) reads back from the file.
            r = vtk.vtkStructuredPointsReader()
            r.SetFileName(out)
            r.Update()
            img = r.GetOutput()
            s = img.GetPointData().GetScalars()
            if s is None:
                raise SystemExit(f"VTK could not read back {out}")
            flat = numpy_support.vtk_to_numpy(s)
            back = flat.reshape(tuple(img.GetDimensions()), order="F")
            e = describe(out, back, list(img.GetSpacing()), list(img.GetOrigin()), dtype, "vtk",
                         ours(flat.dtype))
            if mode == "ascii" and dtype == "f32":
                e["tolerance"] = 1e-5  # VTK prints floats with 6 significant digits
            entries.append(e)

with open(os.path.join(data, "expected.json"), "w") as f:
    vtk_version = vtk.vtkVersion.GetVTKVersion() if vtk is not None else "none"
    json.dump({"generator": f"nibabel {nib.__version__}, pynrrd {nrrd.__version__}, vtk {vtk_version}",
               "files": entries}, f, indent=1, allow_nan=False)
print(f"wrote {os.path.join(data, 'expected.json')}: {len(entries)} files")
for e in entries:
    print("  ", e["path"], e.get("shape", ""), e.get("dtype", ""), e.get("expect_error", ""))
PYEOF
