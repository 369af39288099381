#!/usr/bin/env python3
"""Re-runs the hostile cases of issue 15 against a brickvol binary and counts what holds.

Usage: scripts/hostile.py [BRICKVOL]   (default: target/release/brickvol, else target/debug/brickvol)

Each case runs the binary as a hostile user would (special files, outputs that are inputs,
numbers that crash or hang, non-finite data) and checks the safe outcome; the last lines give
the counts per item of the issue. Needs root for the full-disk case (a tmpfs); nothing outside
a temporary directory is touched. Prints `N passed, M failed`.
"""
import json
import math
import os
import struct
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = sys.argv[1] if len(sys.argv) > 1 else next(
    (p for p in (os.path.join(ROOT, "target/release/brickvol"), os.path.join(ROOT, "target/debug/brickvol"))
     if os.path.exists(p)), "brickvol")

results = []  # (item, name, ok, detail)


def run(args, timeout=60, shell_prefix=None):
    cmd = [BIN] + [str(a) for a in args]
    if shell_prefix:
        cmd = ["sh", "-c", shell_prefix + ' exec "$0" "$@"'] + cmd
    t = time.time()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        return p.returncode, p.stdout, p.stderr, time.time() - t
    except subprocess.TimeoutExpired:
        return None, "", "TIMEOUT", time.time() - t


def case(item, name, ok, detail=""):
    results.append((item, name, bool(ok), detail))


def clean_fail(r, *hints):
    code, _, err, _ = r
    low = err.lower()
    return code == 2 and err.startswith("error:") and "panicked" not in err and all(h.lower() in low for h in hints)


def is_fifo(p):
    import stat
    return os.path.exists(p) and stat.S_ISFIFO(os.lstat(p).st_mode)


def pfm(path):
    b = open(path, "rb").read()
    at = 0
    for _ in range(3):
        at = b.index(b"\n", at) + 1
    return struct.unpack("<%df" % ((len(b) - at) // 4), b[at:])


def psnr(a, b):
    mse = sum((x - y) ** 2 for x, y in zip(a, b)) / len(a)
    return float("inf") if mse == 0 else -10 * math.log10(mse)


def raw_store(d, name, values, dims, ty="f32", brick=8):
    path = os.path.join(d, name + ".raw")
    fmt = {"f32": "f", "u8": "B", "u16": "H", "i16": "h"}[ty]
    with open(path, "wb") as f:
        f.write(struct.pack("<%d%s" % (len(values), fmt), *values))
    st = os.path.join(d, name + ".bvol")
    r = run(["build", path, "--dims", ",".join(map(str, dims)), "--type", ty, "--brick", brick, "-o", st, "--force"])
    assert r[0] == 0, r
    return st


def main():
    d = tempfile.mkdtemp(prefix="hostile-")
    j = lambda *p: os.path.join(d, *p)
    sph = j("s.bvol")
    assert run(["build", "synthetic:sphere", "--dims", "32,32,32", "--brick", "8", "-o", sph])[0] == 0
    ct = j("ct.bvol")
    assert run(["build", "synthetic:ct-phantom", "--dims", "64,64,96", "--brick", "16", "-o", ct])[0] == 0

    # 1. Outputs onto special files.
    fifo = j("pipe.png"); os.mkfifo(fifo)
    link = j("link.png"); os.symlink(fifo, link)
    for out in (fifo, link):
        for cmd in (["render", sph, "-o", out, "--size", "8x8"], ["slice", sph, "-o", out],
                    ["histogram", sph, "-o", out], ["render", sph, "-o", j("x.png"), "--save-scene", out]):
            case(1, " ".join(cmd[:1] + ["→", os.path.basename(out)]), clean_fail(run(cmd, 20), "regular file") and is_fifo(fifo))
    for ext, cmd in (("ply", ["iso", sph, "--iso", "0", "-o"]), ("svg", ["contour", sph, "--iso", "0", "-o"])):
        f = j("pipe." + ext); os.mkfifo(f)
        case(1, cmd[0] + " → FIFO", clean_fail(run(cmd + [f], 20), "FIFO") and is_fifo(f))

    # 2. --save-scene only after success.
    view = j("view.json"); open(view, "w").write('{"size": [8, 8], "step": 0.5}')
    saved = j("saved.json"); open(saved, "w").write("mine")
    r = run(["render", sph, "-o", j("r2.png"), "--scene", view, "--save-scene", saved, "--step", "0"])
    case(2, "--save-scene after a failed frame", clean_fail(r) and open(saved, "rb").read() == b"mine")
    r = run(["render", sph, "-o", j("r2.png"), "--scene", view, "--save-scene", view, "--step", "0"])
    case(2, "--scene X --save-scene X --step 0", clean_fail(r) and '"step": 0.5' in open(view).read())

    # 3. Outputs that are inputs or other outputs.
    tf = j("tf.json"); tf_text = '{"points": [[-1, 1, 1, 1, 0], [1, 1, 1, 1, 0.5]]}'; open(tf, "w").write(tf_text)
    t_png = j("t.png"); open(t_png, "w").write("mine")
    hard = j("hard.json"); os.link(tf, hard)
    soft = j("soft.json"); os.symlink(tf, soft)
    base = ["render", sph, "--size", "8x8"]
    for extra in (["-o", j("o.png"), "--tf", tf, "--save-scene", tf], ["-o", t_png, "--tf", t_png],
                  ["-o", t_png, "--scene", t_png], ["-o", t_png, "--save-scene", t_png],
                  ["-o", j("o.png"), "--float", j("x.pfm"), "--save-scene", j("x.pfm")],
                  ["-o", j("o.png"), "--tf", tf, "--save-scene", hard],
                  ["-o", j("o.png"), "--tf", soft, "--save-scene", tf]):
        case(3, " ".join(os.path.basename(str(a)) for a in extra), clean_fail(run(base + extra), "same file"))
    case(3, "histogram -o t.png --tf t.png", clean_fail(run(["histogram", sph, "-o", t_png, "--tf", t_png]), "same file"))
    case(3, "files kept", open(tf, "rb").read() == tf_text.encode() and open(t_png, "rb").read() == b"mine" and not os.path.exists(j("o.png")))

    # 4. All outputs committed together: a full disk on --float keeps the PNG.
    small = j("small"); os.mkdir(small)
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", small], stderr=subprocess.DEVNULL).returncode == 0:
        try:
            png = os.path.join(small, "r.png"); open(png, "wb").write(b"mine")
            r = run(["render", ct, "-o", png, "--size", "300x300", "--float", os.path.join(small, "r.pfm")])
            case(4, "--float on a full disk keeps the PNG", clean_fail(r, "r.pfm") and open(png, "rb").read() == b"mine")
            r = run(["iso", ct, "--iso", "400", "-o", os.path.join(small, "m.ply")])
            case(18, "iso on a full disk names the output", clean_fail(r, "m.ply", "no space"))
        finally:
            subprocess.run(["umount", small])
    else:
        case(4, "full disk (no tmpfs mount here)", False, "skipped: cannot mount")

    # 5. Long names.
    for cmd, ext in ((["render", sph, "--size", "8x8"], "png"), (["slice", sph], "png"), (["histogram", sph], "svg"),
                     (["iso", sph, "--iso", "0"], "ply"), (["contour", sph, "--iso", "0"], "svg")):
        out = j("a" * (250 - len(ext) - 1) + "." + ext)
        r = run(cmd + ["-o", out])
        case(5, cmd[0] + " -o <250 chars>", r[0] == 0 and os.path.exists(out), r[2][-200:])
    case(5, "256-char name refused first", clean_fail(run(["render", sph, "-o", j("b" * 252 + ".png")]), "255"))

    # 6, 7. Threads, steps.
    for n in ("18446744073709551615", "40000", "0"):
        case(6, "--decode-threads " + n, clean_fail(run(["render", sph, "-o", j("r.png"), "--size", "1x1", "--decode-threads", n], 20), "--decode-threads"))
    for n in ("100000", "0"):
        case(6, "iso --threads " + n, clean_fail(run(["iso", sph, "--iso", "0", "--threads", n], 20), "--threads"))
    case(6, "build --threads 100000", clean_fail(run(["build", "synthetic:sphere", "--dims", "8,8,8", "-o", j("t.bvol"), "--threads", "100000"], 20), "--threads"))
    case(7, "--step 1e-9", clean_fail(run(["render", sph, "-o", j("r.png"), "--size", "1x1", "--step", "1e-9"], 20), "--step"))
    sc = j("step.json"); open(sc, "w").write('{"step": 1e-9, "size": [1, 1]}')
    case(7, "scene step 1e-9", clean_fail(run(["render", sph, "-o", j("r.png"), "--scene", sc], 20), '"step"'))

    # 8. Text inputs.
    pipe = j("tf-pipe.json"); os.mkfifo(pipe)
    big = j("big.json"); open(big, "wb").truncate(2 << 30)
    for flag in ("--tf", "--scene", "--tf2d"):
        for src, hint in ((pipe, "FIFO"), ("/dev/zero", "character device"), (big, "16 MiB")):
            r = run(["render", sph, "-o", j("r.png"), "--size", "8x8", flag, src], 20)
            case(8, flag + " " + hint, clean_fail(r, hint) and r[3] < 5)
    os.remove(big)

    # 9. 2D transfer functions: 20,000 boxes at 32².
    widgets = [{"type": "box", "value": [-1 + i * 1e-4, -1 + i * 1e-4 + 0.05], "gradient": [0, 1e9], "rgba": [1, 1, 1, 0.01]} for i in range(20000)]
    tf2 = j("tf2d.json"); json.dump({"kind": "2d", "widgets": widgets}, open(tf2, "w"))
    r = run(["render", sph, "-o", j("r.png"), "--size", "32x32", "--tf2d", tf2], 120)
    case(9, "20,000 boxes at 32² in %.2f s" % r[3], r[0] == 0 and r[3] < 5, "%.2f s" % r[3])

    # 10. Image memory.
    case(10, "--size 16384x16384", clean_fail(run(["render", sph, "-o", j("r.png"), "--size", "16384x16384"], 20), "GiB"))

    # 11, 12. Hard numbers in the data.
    n = 16
    dims = [n, n, n]
    ball = [(-1.0 if (x - 7.5) ** 2 + (y - 7.5) ** 2 + (z - 7.5) ** 2 > 36 else 1.0) * 100 for z in range(n) for y in range(n) for x in range(n)]
    clean = raw_store(d, "clean", ball, dims)
    spiked = list(ball); spiked[0] = 1e30
    spike = raw_store(d, "spike", spiked, dims)
    grey_tf = j("grey.json"); open(grey_tf, "w").write('{"points": [[-100, 0, 0, 0, 0], [100, 1, 1, 1, 0.2]]}')
    imgs = []
    for st in (clean, spike):
        r = run(["render", st, "-o", j("r.png"), "--float", j("r.pfm"), "--size", "32x32", "--tf", grey_tf, "--tolerance", "0"])
        imgs.append(pfm(j("r.pfm")))
    p = psnr(imgs[0], imgs[1])
    case(11, "one 1e30 voxel: DVR %.1f dB against the clean volume" % p, p > 40, "%.1f dB" % p)
    zinf = raw_store(d, "zinf", [0.0 if x < n // 2 else float("inf") for z in range(n) for y in range(n) for x in range(n)], dims)
    for mode in ("mip", "avg", "dvr", "iso"):
        args = ["render", zinf, "-o", j("r.png"), "--float", j("r.pfm"), "--size", "16x16", "--mode", mode, "--tolerance", "0"]
        if mode == "iso":
            args += ["--iso", "1"]
        r = run(args)
        px = pfm(j("r.pfm")) if r[0] == 0 else [float("nan")]
        case(12, "0 and +Inf: %s not black, no NaN" % mode, r[0] == 0 and max(px) > 0 and all(math.isfinite(v) for v in px))

    # 13. Complete by default.
    r = run(["render", ct, "-o", j("r.png"), "--size", "64x64", "--tolerance", "0", "--json"])
    jj = json.loads(r[1]) if r[0] == 0 else {}
    case(13, "default render is complete", jj.get("bricks_missing") == 0 and jj.get("progressive") is False)

    # 14. Estimates at coarse levels.
    for mode in ("mip", "minip", "avg", "iso"):
        args = ["render", ct, "-o", j("r.png"), "--size", "48x48", "--mode", mode, "--tolerance", "50", "--json"]
        if mode == "iso":
            args += ["--iso", "300"]
        r = run(args)
        est = json.loads(r[1]).get("error_estimate") if r[0] == 0 else 0
        case(14, "%s coarse estimate %s" % (mode, est), est is None or (isinstance(est, float) and est > 0))

    # 15. Presets, 2D histograms, slices, f64 input.
    for name, vals, dd in (("const", [7.0] * 64, [4, 4, 4]), ("one", [3.0], [1, 1, 1]),
                           ("wide", [-3.4e38 if i % 2 else 3.4e38 for i in range(64)], [4, 4, 4])):
        st = raw_store(d, name, vals, dd, brick=4)
        r = run(["render", st, "-o", j("r.png"), "--size", "8x8"])
        case(15, "default preset on " + name, r[0] == 0, r[2][-200:])
    big_vals = raw_store(d, "e30", [1e30 + (i % 7) * 1e24 for i in range(4096)], dims)
    r = run(["histogram", big_vals, "-o", j("h.png"), "--2d", "--json"])
    counted = json.loads(r[1]).get("counted", 0) if r[0] == 0 else 0
    case(15, "histogram --2d near 1e30 counts %s of 4096" % counted, counted == 4096)
    allinf = raw_store(d, "allinf", [float("inf")] * 64, [4, 4, 4], brick=4)
    r = run(["histogram", allinf, "-o", j("h.png"), "--2d"])
    case(15, "all +Inf is not 'all NaN'", "all nan" not in r[2].lower() and "panicked" not in r[2], r[2][-200:])
    halves = raw_store(d, "halves", [-3.4e38 if x < 8 else 3.4e38 for z in range(n) for y in range(n) for x in range(n)], dims)
    r = run(["slice", halves, "-o", j("p.png"), "--plane", "8,8,8,1,0.3,0.2", "--iso", "0", "--json"])
    lines = json.loads(r[1])["isolines"][0]["polylines"] if r[0] == 0 else 0
    case(15, "oblique slice across ±3.4e38 finds the isoline", lines > 0)

    # 16. bench flags.
    for c in ("0", "17592186044416"):
        case(16, "bench render --cache " + c, clean_fail(run(["bench", "render", "--store", sph, "--cache", c, "--out", j("bench")], 30), "--cache"))
    case(16, "bench --out inside a store", clean_fail(run(["bench", "render", "--store", sph, "--out", os.path.join(sph, "b")], 30), "store"))

    # 17. Negative numbers are values.
    for extra in (["--zoom", "-1"], ["--tolerance", "-1"]):
        r = run(["render", sph, "-o", j("r.png")] + extra)
        case(17, " ".join(extra), clean_fail(r, extra[0]) and "unexpected argument" not in r[2])
    r = run(["iso", sph, "--iso", "-1e-42"])
    case(17, "iso --iso -1e-42", r[0] == 0)
    r = run(["slice", sph, "-o", j("r.png"), "--index", "-1"])
    case(17, "slice --index -1", r[0] == 2 and "unexpected argument" not in r[2])

    # 18. Errors a person can act on.
    for z in ("1e38", "1e-38"):
        case(18, "--zoom " + z, clean_fail(run(["render", sph, "-o", j("r.png"), "--zoom", z]), "--zoom " + z))
    bom = j("bom.json"); open(bom, "w", encoding="utf-8").write("\ufeff" + tf_text)
    case(18, "BOM in a TF file", run(["render", sph, "-o", j("r.png"), "--size", "8x8", "--tf", bom])[0] == 0)
    lst = j("list.json"); open(lst, "w").write("[]")
    r = run(["render", sph, "-o", j("r.png"), "--tf", lst])
    case(18, "[] as a TF", clean_fail(r, "JSON object") and "Json" not in r[2])
    r = run(["iso", sph, "--iso", "1e30"])
    case(18, "empty mesh says so", r[0] == 0 and "empty" in r[1] and "boundary edges" not in r[1])
    r = run(["contour", sph, "--iso", "1e-300", "-o", j("c.svg")])
    case(18, "1e-300 printed short", "0.0000000000" not in r[1] + r[2])

    # Report.
    by_item = {}
    for item, name, ok, detail in results:
        by_item.setdefault(item, [0, 0])[0 if ok else 1] += 1
        print("%s item %2d: %s%s" % ("ok  " if ok else "FAIL", item, name, "" if ok or not detail else "  (" + detail + ")"))
    print()
    for item in sorted(by_item):
        print("item %2d: %d of %d hold" % (item, by_item[item][0], sum(by_item[item])))
    passed = sum(1 for r in results if r[2])
    print("%d passed, %d failed" % (passed, len(results) - passed))
    return 0 if passed == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
