#!/usr/bin/env bash
# Side-by-side GPU render benchmark on the same backend: `brickvol render --gpu` against VTK's
# vtkGPUVolumeRayCastMapper (OpenGL through EGL: llvmpipe on a machine without a GPU) and pygfx's
# wgpu volume rendering (Vulkan: lavapipe on a machine without a GPU), same volume, image size,
# camera and transfer function, alternated in one invocation. The CPU renderer runs beside them
# for scale.
#
#   scripts/bench-render-gpu-vs-peers.sh [-n ROUNDS] [-f FRAMES] [-b BIN] [-s WxH] [-d X,Y,Z]
#                                        [-m VARIANTS]
#
#   -n ROUNDS      rounds (default 3); each round runs every variant once for each tool
#   -f FRAMES      timed frames per round and tool, after a warm-up frame (default 3)
#   -b BIN         brickvol binary (default target/release/brickvol, built when missing)
#   -s WxH         image size (default 512x512)
#   -d X,Y,Z       phantom dims (default 256,256,256)
#   -m VARIANTS    comma list of dvr, shaded, mip (default dvr,shaded,mip)
#
# Pairs, each on one backend (both sides software where there is no GPU):
#   dvr, shaded   brickvol --gpu --adapter gl        vs VTK vtkGPUVolumeRayCastMapper (EGL)
#   mip           brickvol --gpu --adapter vulkan    vs pygfx VolumeMipMaterial (Vulkan)
#                 and brickvol --gpu --adapter gl    vs VTK's GPU mapper in MIP
# Steps: 0.5 voxel of the smallest spacing for ours and VTK (pygfx picks its own, about one a
# voxel); our ERT and empty-space skipping at their defaults; preset ct-bone (VTK and pygfx get
# the same control points). Timing: warm frames. Ours: the median `warm_seconds` of `render --gpu
# --frames N+1 --json` (each frame plans, casts, reads the image back); VTK: `Render()` +
# `WaitForCompletion()`; pygfx: `canvas.draw()` (render + read-back). Only ratios from one
# invocation compare: the machine is shared.
#
# Quality: PSNR of each image against our CPU reference of the variant (step 0.25, no ERT, no
# skipping; scripts/psnr.py). VTK and pygfx read back 8 bits a channel.
#
# Peers: scripts/install-peers.sh (vtk, pygfx into a venv outside the project; PEERS_VENV).
# Writes out/bench/gpu-vs-peers/results.md and results.tsv.
set -euo pipefail
cd "$(dirname "$0")/.."

rounds=3
frames=3
bin=target/release/brickvol
size=512x512
dims=256,256,256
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
if ! [[ -x $py ]] || ! "$py" -c 'import vtk, numpy, pygfx' 2> /dev/null; then
  echo "$py with vtk, pygfx and numpy missing: scripts/install-peers.sh" >&2
  exit 2
fi
# Mesa's loaders print this on every start without a session; it says nothing about the run.
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}

work=out/bench/gpu-vs-peers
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
tf=$work/ct-bone.json
cat > "$tf" << 'EOF'
{"points": [
  [150, 0.90, 0.82, 0.70, 0.0],
  [300, 0.95, 0.88, 0.76, 0.25],
  [700, 1.0, 0.97, 0.92, 0.8],
  [2000, 1.0, 1.0, 1.0, 0.95]
]}
EOF

ours_flags() {
  case "$1" in dvr) echo "--no-shade" ;; shaded) echo "" ;; mip) echo "--mode mip" ;; esac
}
vtk_flags() {
  case "$1" in dvr) echo "" ;; shaded) echo "--shade" ;; mip) echo "--mode mip" ;; esac
}
# brickvol warm seconds from its JSON on stdin
warm() { "$py" -c 'import json,sys; d=json.load(sys.stdin); print(d["warm_seconds"], d.get("adapter") or "cpu")'; }

# A peer's JSON on stdin -> one results row per timed frame; the median on stderr.
# peer_rows ROUND VARIANT TOOL LABEL_KEY
peer_rows() {
  "$py" -c '
import json, sys
r, v, tool, key = sys.argv[1:]
d = json.load(sys.stdin)
label, m, w = d[key], d["seconds_median"], d["warmup_seconds"]
for s in d["seconds"]:
    print(f"{r}\t{v}\t{tool}\t{s}\t{label}")
print(f"round {r}  {v:<7} {tool:<16} {m:7.3f} s  (warm-up {w:.2f} s)", file=sys.stderr)
' "$@"
}

echo "references (CPU, step 0.25, no ERT, no skipping):"
for v in "${vlist[@]}"; do
  # shellcheck disable=SC2046
  "$bin" render "$store" -o "$work/ref-$v.png" --size "$size" --step 0.25 --ert 0 --no-ess \
    --tolerance 0 --tf "$tf" $(ours_flags "$v") --float "$work/ref-$v.pfm" 2>&1 | sed 's/^/  /'
done

results=$work/results.tsv
: > "$results"
load_before=$(uptime)
for ((r = 1; r <= rounds; r++)); do
  for v in "${vlist[@]}"; do
    runs=("cpu:" "gl:--gpu --adapter gl")
    [[ $v == mip ]] && runs+=("vulkan:--gpu --adapter vulkan")
    for spec in "${runs[@]}"; do
      name=${spec%%:*}
      # shellcheck disable=SC2046,SC2086
      out=$("$bin" render "$store" -o "$work/ours-$name-$v.png" --size "$size" --step 0.5 --tf "$tf" \
        $(ours_flags "$v") ${spec#*:} --frames $((frames + 1)) --json --float "$work/ours-$name-$v.pfm" | warm)
      read -r secs adapter <<< "$out"
      printf '%s\t%s\tbrickvol-%s\t%s\t%s\n' "$r" "$v" "$name" "$secs" "$adapter" >> "$results"
      printf 'round %d  %-7s brickvol %-7s %7.3f s  (%s)\n' "$r" "$v" "$name" "$secs" "$adapter"
    done
    # shellcheck disable=SC2046
    json=$("$py" scripts/vtk_render_peer.py "$raw" --tf "$tf" --size "$size" --step 0.5 --mapper gpu \
      --runs "$frames" $(vtk_flags "$v") --float "$work/vtk-$v.pfm" 2> /dev/null)
    echo "$json" | peer_rows "$r" "$v" vtk-gpu render_window >> "$results"
    if [[ $v == mip ]]; then
      json=$("$py" scripts/pygfx_render_peer.py "$raw" --tf "$tf" --size "$size" --backend vulkan \
        --runs "$frames" --float "$work/pygfx-$v.pfm" 2> /dev/null)
      echo "$json" | peer_rows "$r" "$v" pygfx-vulkan adapter >> "$results"
    fi
  done
done
load_after=$(uptime)

for v in "${vlist[@]}"; do
  for img in "$work"/ours-*-"$v".pfm "$work/vtk-$v.pfm" "$work/pygfx-$v.pfm"; do
    [[ -f $img ]] && "$py" scripts/psnr.py "$work/ref-$v.pfm" "$img" --json
  done
done > "$work/psnr.jsonl"

model=$(lscpu 2> /dev/null | sed -n 's/^Model name:[[:space:]]*//p' | head -1)
"$py" - "$results" "$work/psnr.jsonl" "$model" "$(nproc)" "$load_before" "$load_after" "$size" "$dims" \
  "$rounds" "$frames" << 'EOF' | tee "$work/results.md"
import json, os, statistics, sys
results, psnr_path, model, nproc, before, after, size, dims, rounds, frames = sys.argv[1:]
rows = [l.rstrip("\n").split("\t") for l in open(results)]
psnr = {}
for line in open(psnr_path):
    d = json.loads(line)
    stem = os.path.basename(d["image"]).rsplit(".", 1)[0]
    psnr[stem] = d["psnr_db"]
load = lambda s: s.split("load average:")[-1].strip()
print(f"\n**GPU renderer vs peers** — {size} image, phantom {dims.replace(',', '×')} i16, {rounds} rounds "
      f"of {frames} warm frames\n")
print(f"Machine: {model}, {nproc} cores; load average {load(before)} before, {load(after)} after.\n")
print("| variant | tool | adapter | s, median (min) | PSNR dB |")
print("|---|---|---|---|---|")
tools = []
for r in rows:
    if (r[1], r[2]) not in tools:
        tools.append((r[1], r[2]))
med = {}
for v, t in tools:
    s = [float(r[3]) for r in rows if r[1] == v and r[2] == t]
    adapter = next(r[4] for r in rows if r[1] == v and r[2] == t)
    med[(v, t)] = statistics.median(s)
    stem = {"vtk-gpu": f"vtk-{v}", "pygfx-vulkan": f"pygfx-{v}"}.get(t, f"ours-{t.split('-', 1)[1]}-{v}")
    print(f"| {v} | {t} | {adapter} | {statistics.median(s):.3f} ({min(s):.3f}) | {psnr.get(stem, float('nan')):.1f} |")
print()
for (v, ours, peer) in [(v, "brickvol-gl", "vtk-gpu") for v in ("dvr", "shaded", "mip")] + [("mip", "brickvol-vulkan", "pygfx-vulkan")]:
    if (v, ours) in med and (v, peer) in med:
        ratio = med[(v, peer)] / med[(v, ours)]
        print(f"- {v}: {peer} / {ours} = {ratio:.2f}× (goal ≥ 3×: {'met' if ratio >= 3 else 'not met'})")
EOF
