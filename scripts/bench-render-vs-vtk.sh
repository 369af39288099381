#!/usr/bin/env bash
# Side-by-side render benchmark: `brickvol render` against VTK's vtkFixedPointVolumeRayCastMapper
# (scripts/vtk_render_peer.py, 2 threads) on the same volume, image size, step, camera and
# transfer function, alternated in one invocation.
#
#   scripts/bench-render-vs-vtk.sh [-n ROUNDS] [-f VTK_FRAMES] [-b BIN] [-s WxH] [-d X,Y,Z]
#                                  [-m VARIANTS]
#
#   -n ROUNDS      rounds (default 5); each round runs every variant once for each tool
#   -f FRAMES      timed VTK frames per round, after its warm-up frame (default 3)
#   -b BIN         brickvol binary (default target/release/brickvol, built with
#                  `cargo build --release -p brickvol` when missing)
#   -s WxH         image size (default 512x512)
#   -d X,Y,Z       phantom dims (default 512,512,512)
#   -m VARIANTS    comma list of dvr, shaded, mip (default dvr,shaded,mip)
#
# Input: the synthetic CT phantom (`brickvol gen ct-phantom --dims X,Y,Z`, i16, the whole body
# resampled to those dims: 0.7×0.7×3.65 mm at 512³) as a raw file, and a store built from it with
# default options, both under out/bench/vs-vtk/ (git-ignored) and made only when missing. The page
# cache is warmed for both before the first run.
#
# Variants (all at --step 0.5 level-0 voxels of the smallest spacing, ERT and empty-space skipping
# at their defaults, preset ct-bone; VTK gets the same control points as JSON, checked to render
# bit for bit like the preset in our renderer):
#   dvr     emission–absorption, unshaded (`--no-shade`; VTK ShadeOff)
#   shaded  Blinn–Phong headlight shading (ours by default; VTK ShadeOn, same coefficients)
#   mip     maximum intensity projection (`--mode mip`; VTK SetBlendModeToMaximumIntensity)
#
# Timing: both warm. Ours is the median `warm_seconds` of `brickvol render --until-complete
# --frames N+1 --json`: N frames after a first one that opens the store and decodes the bricks;
# VTK's is the wall time of each `vtkRenderWindow.Render()` after one warm-up frame in its process
# (which also builds its min-max volume and, shaded, the gradients of the whole volume; its time
# is listed apart). Only ratios from one invocation compare: the machine is shared.
#
# Quality: PSNR (RGB in [0, 1], peak 1; scripts/psnr.py) of each tool's last image against our
# reference of the same variant (`--step 0.25 --ert 0 --no-ess`, float output). VTK reads its
# 8-bit framebuffer back.
#
# Prints the load (uptime) before and after, every run, and a Markdown table; writes the table to
# out/bench/vs-vtk/results.md and every run to results.tsv.
set -euo pipefail
cd "$(dirname "$0")/.."

rounds=5
frames=3
bin=target/release/brickvol
size=512x512
dims=512,512,512
variants=dvr,shaded,mip
py=${PEERS_VENV:-/work/peers-venv}/bin/python
while [[ $# -gt 0 ]]; do
  case "$1" in
    -n) rounds=$2; shift 2 ;;
    -f) frames=$2; shift 2 ;;
    -b) bin=$2; shift 2 ;;
    -s) size=$2; shift 2 ;;
    -d) dims=$2; shift 2 ;;
    -m) variants=$2; shift 2 ;;
    *) echo "unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
  esac
done
IFS=, read -r -a vlist <<< "$variants"
for v in "${vlist[@]}"; do
  case "$v" in dvr | shaded | mip) ;; *) echo "unknown variant $v (dvr, shaded, mip)" >&2; exit 2 ;; esac
done

if [[ ! -x $bin ]]; then
  [[ $bin == target/release/brickvol ]] || { echo "$bin missing" >&2; exit 2; }
  cargo build --release -p brickvol
fi
if ! [[ -x $py ]] || ! "$py" -c 'import vtk, numpy' 2> /dev/null; then
  echo "$py with vtk and numpy missing: scripts/install-peers.sh" >&2
  exit 2
fi

work=out/bench/vs-vtk
mkdir -p "$work"
tag=ct-phantom-${dims//,/x}
raw=$work/$tag.raw
store=$work/$tag.bvol
if [[ ! -f $raw || ! -f $raw.json ]]; then
  "$bin" gen ct-phantom --dims "$dims" -o "$raw" --force
fi
if [[ ! -d $store || $raw -nt $store ]]; then
  "$bin" build "$raw" -o "$store" --force > /dev/null
fi

# The ct-bone preset of crates/render/src/tf.rs as our JSON transfer function, for VTK.
tf=$work/ct-bone.json
cat > "$tf" << 'EOF'
{"points": [
  [150, 0.90, 0.82, 0.70, 0.0],
  [300, 0.95, 0.88, 0.76, 0.25],
  [700, 1.0, 0.97, 0.92, 0.8],
  [2000, 1.0, 1.0, 1.0, 0.95]
]}
EOF
"$bin" render "$store" -o "$work/check-preset.png" --size 64x64 --preset ct-bone --until-complete --float "$work/check-preset.pfm" 2> /dev/null
"$bin" render "$store" -o "$work/check-tf.png" --size 64x64 --tf "$tf" --until-complete --float "$work/check-tf.pfm" 2> /dev/null
cmp -s "$work/check-preset.pfm" "$work/check-tf.pfm" || {
  echo "$tf no longer renders like --preset ct-bone: update it from crates/render/src/tf.rs" >&2
  exit 2
}

ours_flags() { # variant -> brickvol render flags
  case "$1" in
    dvr) echo "--no-shade" ;;
    shaded) echo "" ;;
    mip) echo "--mode mip" ;;
  esac
}
vtk_flags() {
  case "$1" in
    dvr) echo "" ;;
    shaded) echo "--shade" ;;
    mip) echo "--mode mip" ;;
  esac
}

cat "$raw" > /dev/null # warm the page cache for both
find "$store" -type f -exec cat {} + > /dev/null

echo "references (step 0.25, no ERT, no skipping):"
for v in "${vlist[@]}"; do
  # shellcheck disable=SC2046
  "$bin" render "$store" -o "$work/ref-$v.png" --size "$size" --step 0.25 --ert 0 --no-ess \
    --tolerance 0 --until-complete \
    --preset ct-bone $(ours_flags "$v") --float "$work/ref-$v.pfm" 2>&1 | sed 's/^/  /'
done

results=$work/results.tsv
: > "$results"
load_before=$(uptime)
echo "load before: $load_before"
for ((r = 1; r <= rounds; r++)); do
  for v in "${vlist[@]}"; do
    # shellcheck disable=SC2046
    json=$("$bin" render "$store" -o "$work/ours-$v.png" --size "$size" --step 0.5 --preset ct-bone \
      $(ours_flags "$v") --until-complete --frames $((frames + 1)) --json --float "$work/ours-$v.pfm")
    secs=$(echo "$json" | "$py" -c 'import json,sys; print(json.load(sys.stdin)["warm_seconds"])')
    printf '%s\t%s\tbrickvol\t%s\t\n' "$r" "$v" "$secs" >> "$results"
    printf 'round %d  %-7s brickvol %7.3f s\n' "$r" "$v" "$secs"

    # shellcheck disable=SC2046
    json=$("$py" scripts/vtk_render_peer.py "$raw" --tf "$tf" --size "$size" --step 0.5 \
      --threads 2 --runs "$frames" $(vtk_flags "$v") -o "$work/vtk-$v.png" --float "$work/vtk-$v.pfm")
    echo "$json" > "$work/vtk-$v.json"
    echo "$json" | "$py" -c '
import json, sys
d = json.load(sys.stdin)
r, v = sys.argv[1], sys.argv[2]
w = d["warmup_seconds"]
for s in d["seconds"]:
    print(f"{r}\t{v}\tvtk\t{s}\t{w}")
' "$r" "$v" >> "$results"
    echo "$json" | "$py" -c '
import json, sys
d = json.load(sys.stdin)
m, n, w = d["seconds_median"], len(d["seconds"]), d["warmup_seconds"]
print(f"round {sys.argv[1]}  {sys.argv[2]:<7} vtk      {m:7.3f} s (median of {n} frames; warm-up {w:.2f} s)")
' "$r" "$v"
  done
done
load_after=$(uptime)
echo "load after:  $load_after"

for v in "${vlist[@]}"; do
  for who in ours vtk; do
    "$py" scripts/psnr.py "$work/ref-$v.pfm" "$work/$who-$v.pfm" --json
  done
done > "$work/psnr.jsonl"

model=$(lscpu 2> /dev/null | sed -n 's/^Model name:[[:space:]]*//p' | head -1)
[[ -n $model ]] || model=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')
"$py" - "$results" "$work/psnr.jsonl" "$work/vtk-${vlist[0]}.json" "$model" "$(nproc)" \
  "$load_before" "$load_after" "$size" "$dims" "$rounds" "$frames" << 'EOF' | tee "$work/results.md"
import json, statistics, sys
results, psnr_path, vtk_json, model, nproc, before, after, size, dims, rounds, frames = sys.argv[1:]
rows = [l.rstrip("\n").split("\t") for l in open(results)]
psnr = {}
for line in open(psnr_path):
    d = json.loads(line)
    who = "vtk" if "/vtk-" in d["image"] else "ours"
    variant = d["image"].rsplit("-", 1)[1].split(".")[0]
    psnr[(variant, who)] = d["psnr_db"]
vtk = json.load(open(vtk_json))
variants = []
for r in rows:
    if r[1] not in variants:
        variants.append(r[1])
load = lambda s: s.split("load average:")[-1].strip()
print(f"\n**Renderer vs VTK** — {size} image, 0.5-voxel steps, phantom {dims.replace(',', '×')} i16, "
      f"{rounds} rounds (VTK: {frames} timed frames a round after a warm-up frame)\n")
print(f"Machine: {model}, {nproc} cores; load average {load(before)} before, {load(after)} after. "
      f"VTK {vtk['vtk_version']} ({vtk['mapper']}, {vtk['threads']} threads, {vtk['render_window']}).\n")
print("| variant | brickvol s, median (min) | VTK s, median (min) | VTK warm-up s | VTK / brickvol | "
      "PSNR brickvol | PSNR VTK |")
print("|---|---|---|---|---|---|---|")
labels = {"dvr": "DVR unshaded", "shaded": "DVR shaded", "mip": "MIP"}
verdict = []
for v in variants:
    ours = [float(r[3]) for r in rows if r[1] == v and r[2] == "brickvol"]
    theirs = [float(r[3]) for r in rows if r[1] == v and r[2] == "vtk"]
    warm = [float(r[4]) for r in rows if r[1] == v and r[2] == "vtk"]
    om, vm = statistics.median(ours), statistics.median(theirs)
    ratio = vm / om
    po, pv = psnr.get((v, "ours"), float("nan")), psnr.get((v, "vtk"), float("nan"))
    print(f"| {labels[v]} | {om:.3f} ({min(ours):.3f}) | {vm:.3f} ({min(theirs):.3f}) | "
          f"{statistics.median(warm):.2f} | {ratio:.2f}× | {po:.1f} dB | {pv:.1f} dB |")
    verdict.append((v, ratio, po))
print("\nVTK / brickvol > 1 means brickvol is faster. PSNR against our reference of the same variant "
      "(step 0.25, no ERT, no skipping).")
for v, ratio, po in verdict:
    ok = ratio >= 3.0 and po >= 40.0
    print(f"- {labels[v]}: goal (≥ 3× faster than VTK at ≥ 40 dB) {'met' if ok else 'not met'}: "
          f"{ratio:.2f}×, {po:.1f} dB")
EOF
