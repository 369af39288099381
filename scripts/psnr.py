#!/usr/bin/env python3
"""PSNR (dB) of images against a reference: RGB in [0, 1], peak 1.

    python3 scripts/psnr.py REFERENCE IMAGE... [--json] [--mask-diff]

Images are PFM (`PF`, float RGB, rows bottom-up; the scale's sign gives the byte order) or 8-bit
PNG (greyscale, RGB or RGBA, non-interlaced; divided by 255, alpha ignored). PFM rows are turned
top-down so that a PFM and a PNG of one frame compare pixel for pixel. Prints one line per image:
PSNR, RMSE, the largest channel error and the share of pixels whose largest channel error is over
1/255 (or one JSON object per line with --json). Identical images have infinite PSNR. Needs numpy.
"""

import json
import math
import struct
import sys
import zlib

import numpy as np


def read_pfm(path):
    with open(path, "rb") as f:
        data = f.read()
    parts = data.split(b"\n", 3)
    if parts[0] not in (b"PF", b"Pf"):
        raise ValueError(f"{path}: not a PFM")
    w, h = (int(v) for v in parts[1].split())
    scale = float(parts[2])
    ch = 3 if parts[0] == b"PF" else 1
    dt = "<f4" if scale < 0 else ">f4"
    img = np.frombuffer(parts[3], dtype=dt, count=w * h * ch).reshape(h, w, ch)[::-1]
    if ch == 1:
        img = np.repeat(img, 3, axis=2)
    return img.astype(np.float64)


def read_png(path):
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG")
    pos, idat, hdr = 8, [], None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        pos += 12 + n
    w, h, depth, ctype, _, _, interlace = hdr
    channels = {0: 1, 2: 3, 4: 2, 6: 4}.get(ctype)
    if depth != 8 or channels is None or interlace:
        raise ValueError(f"{path}: only 8-bit grey/RGB/RGBA non-interlaced PNG is read")
    raw = zlib.decompress(b"".join(idat))
    stride = w * channels
    out = np.zeros((h, stride), dtype=np.int32)
    prev = np.zeros(stride, dtype=np.int32)
    for y in range(h):
        filt = raw[y * (stride + 1)]
        line = np.frombuffer(raw, dtype=np.uint8, count=stride, offset=y * (stride + 1) + 1).astype(np.int32)
        if filt == 0:
            cur = line
        elif filt == 2:
            cur = (line + prev) & 0xFF
        else:
            cur = np.zeros(stride, dtype=np.int32)
            for x in range(stride):
                a = cur[x - channels] if x >= channels else 0
                b = prev[x]
                c = prev[x - channels] if x >= channels else 0
                if filt == 1:
                    p = a
                elif filt == 3:
                    p = (a + b) // 2
                else:  # Paeth
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                cur[x] = (line[x] + p) & 0xFF
        out[y] = cur
        prev = cur
    img = out.reshape(h, w, channels).astype(np.float64) / 255.0
    if channels <= 2:
        return np.repeat(img[:, :, :1], 3, axis=2)
    return img[:, :, :3]


def read(path):
    with open(path, "rb") as f:
        magic = f.read(2)
    return read_pfm(path) if magic in (b"PF", b"Pf") else read_png(path)


def compare(ref, img):
    if ref.shape != img.shape:
        raise ValueError(f"sizes differ: {ref.shape[1]}x{ref.shape[0]} vs {img.shape[1]}x{img.shape[0]}")
    d = np.clip(img, 0.0, 1.0) - np.clip(ref, 0.0, 1.0)
    mse = float(np.mean(d * d))
    per_px = np.max(np.abs(d), axis=2)
    return {
        "psnr_db": math.inf if mse == 0 else 10.0 * math.log10(1.0 / mse),
        "rmse": math.sqrt(mse),
        "max_abs": float(per_px.max()),
        "share_over_1_255": float(np.mean(per_px > 1.0 / 255.0 + 1e-9)),
    }


def main(argv):
    as_json = "--json" in argv
    paths = [a for a in argv if not a.startswith("--")]
    if len(paths) < 2:
        sys.exit(__doc__)
    ref = read(paths[0])
    for p in paths[1:]:
        r = compare(ref, read(p))
        if as_json:
            print(json.dumps({"reference": paths[0], "image": p, **r}))
        else:
            print(f"{p}: PSNR {r['psnr_db']:.2f} dB  RMSE {r['rmse']:.5f}  max {r['max_abs']:.4f}  "
                  f"{100 * r['share_over_1_255']:.2f}% of pixels off by > 1/255")


if __name__ == "__main__":
    main(sys.argv[1:])
