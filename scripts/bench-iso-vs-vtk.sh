#!/usr/bin/env bash
# Side-by-side isosurface benchmark: `brickvol iso` on a warm store against VTK's
# vtkFlyingEdges3D (scripts/vtk_iso_peer.py, STDThread backend, 2 threads) on the same volume and
# isovalue, alternated in one invocation.
#
#   scripts/bench-iso-vs-vtk.sh [-n ROUNDS] [-r RUNS] [-t THREADS] [-b BIN] [-d X,Y,Z]
#                               [-c CASES] [-C CACHE_MIB]
#
#   -n ROUNDS      rounds (default 3); each round runs every case and normals variant once for
#                  each tool, ours first in odd rounds and VTK first in even ones
#   -r RUNS        timed warm runs per process and variant (default 5); ours runs RUNS + 1 times
#                  (`--repeat`), the first opening the store and decoding the bricks; VTK runs one
#                  untimed warm-up and then RUNS
#   -t THREADS     threads for both (default 2: `brickvol iso --threads`, vtkSMPTools)
#   -b BIN         brickvol binary (default $BRICKVOL, else target/release/brickvol, built with
#                  `cargo build --release -p brickvol` when missing)
#   -d X,Y,Z       dims of both datasets (default 512,512,512)
#   -c CASES       comma list of DATASET:ISO, DATASET one of ml, ct (default
#                  ml:0.5,ct:400,ct:-500: Marschner–Lobb at its iso 0.5; the CT phantom at bone
#                  (400 HU: cancellous bone and the table are 250, ribs 850, cortical 1000) and
#                  at skin (−500 HU, halfway between air −1000 and fat −100; it also finds the
#                  lungs, −850, and the air pockets; datasets-synthetic/src/phantom.rs))
#   -C CACHE_MIB   our brick cache budget (default: `brickvol iso`'s default); the JSON's cache
#                  evictions are in the CSV: with evictions the warm runs decode again
#
# Input, made only when missing, under out/bench/ (git-ignored): `brickvol gen marschner-lobb
# --dims X,Y,Z` (f32 on [-1,1]³) and `brickvol gen ct-phantom --dims X,Y,Z` (i16 HU, the whole
# body resampled: 0.7×0.7×3.65 mm at 512³) as raw files with their JSON sidecars, and stores built
# from them with default options (`brickvol build RAW -o STORE`). The page cache is warmed for
# raw files and stores before the first run.
#
# Timing: both warm, both with vertex normals and then both without (`--no-normals`; VTK
# ComputeNormals off). Ours: the runs after the first of `brickvol iso STORE --iso V --repeat
# RUNS+1 --json` (each a whole extraction to one indexed mesh in memory, no file written). VTK:
# each `Update()` of vtkFlyingEdges3D on the memory-mapped raw volume (ComputeScalars off; see the
# peer's header). Medians, min and max are over all timed runs of all rounds. Only ratios from one
# invocation compare: the machine is shared.
#
# Agreement: triangle and vertex counts of both (they may differ slightly: we resolve ambiguous
# cells with MC33's asymptotic decider and interior test, VTK's flying edges uses its own case
# table) and the relative difference of the surface areas, ours from `--json` "area", VTK's from
# vtkMassProperties, both in world units².
#
# Prints the machine, the load (uptime) before and after, every run, and a Markdown table; writes
# the table to out/bench/iso-vs-vtk/results.md, one row per case and variant to summary.csv, and
# every timed run to runs.csv (with the 1-minute load average after its process).
set -euo pipefail
cd "$(dirname "$0")/.."

rounds=3
runs=5
threads=2
bin=${BRICKVOL:-target/release/brickvol}
dims=512,512,512
cases=ml:0.5,ct:400,ct:-500
cache=
py=${PEERS_VENV:-/work/peers-venv}/bin/python
while [[ $# -gt 0 ]]; do
  case "$1" in
    -n) rounds=$2; shift 2 ;;
    -r) runs=$2; shift 2 ;;
    -t) threads=$2; shift 2 ;;
    -b) bin=$2; shift 2 ;;
    -d) dims=$2; shift 2 ;;
    -c) cases=$2; shift 2 ;;
    -C) cache=$2; shift 2 ;;
    *) echo "unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
  esac
done
IFS=, read -r -a clist <<< "$cases"
for c in "${clist[@]}"; do
  case "${c%%:*}" in ml | ct) ;; *) echo "unknown dataset in case $c (ml, ct)" >&2; exit 2 ;; esac
  [[ $c == *:* && -n ${c#*:} ]] || { echo "case $c: give DATASET:ISO" >&2; exit 2; }
done

if [[ ! -x $bin ]]; then
  [[ $bin == target/release/brickvol ]] || { echo "$bin missing" >&2; exit 2; }
  cargo build --release -p brickvol
fi
if ! [[ -x $py ]] || ! "$py" -c 'import vtk, numpy' 2> /dev/null; then
  echo "$py with vtk and numpy missing: scripts/install-peers.sh" >&2
  exit 2
fi

work=out/bench/iso-vs-vtk
mkdir -p "$work"
tag=${dims//,/x}
[[ $dims == 512,512,512 ]] && tag=512
raw_of() { echo "out/bench/$1$tag.raw"; }
store_of() { echo "out/bench/$1$tag.bvol"; }
gen_name() { case "$1" in ml) echo marschner-lobb ;; ct) echo ct-phantom ;; esac; }
label_of() {
  case "$1" in
    ml) echo "Marschner–Lobb ${dims//,/×} f32" ;;
    ct) echo "CT phantom ${dims//,/×} i16" ;;
  esac
}

datasets=()
for c in "${clist[@]}"; do
  d=${c%%:*}
  [[ " ${datasets[*]} " == *" $d "* ]] || datasets+=("$d")
done
for d in "${datasets[@]}"; do
  raw=$(raw_of "$d")
  store=$(store_of "$d")
  if [[ ! -f $raw || ! -f $raw.json ]]; then
    "$bin" gen "$(gen_name "$d")" --dims "$dims" -o "$raw" --force
  fi
  if [[ ! -d $store || $raw -nt $store ]]; then
    "$bin" build "$raw" -o "$store" --force > /dev/null
  fi
  cat "$raw" > /dev/null # warm the page cache for both
  find "$store" -type f -exec cat {} + > /dev/null
done

ours_args=(--threads "$threads")
[[ -n $cache ]] && ours_args+=(--cache "$cache")

runs_csv=$work/runs.csv
echo "round,dataset,iso,normals,tool,run,seconds,triangles,vertices,area,cache_evictions,load1" > "$runs_csv"

run_ours() { # round dataset iso normals(on|off)
  local r=$1 d=$2 iso=$3 n=$4 flags=()
  [[ $n == off ]] && flags=(--no-normals)
  "$bin" iso "$(store_of "$d")" --iso "$iso" --repeat $((runs + 1)) --json "${ours_args[@]}" \
    "${flags[@]}" > "$work/ours-$d$iso-$n.json"
  "$py" - "$work/ours-$d$iso-$n.json" "$r" "$d" "$iso" "$n" "$(cut -d' ' -f1 /proc/loadavg)" \
    >> "$runs_csv" << 'EOF'
import json, sys
path, r, d, iso, n, load = sys.argv[1:]
j = json.load(open(path))
for i, s in enumerate(j["runs"][1:], 1):
    print(f"{r},{d},{iso},{n},brickvol,{i},{s},{j['triangles']},{j['vertices']},{j['area']},"
          f"{j['cache_evictions']},{load}")
ws = j["runs"][1:]
print(f"round {r}  {d}:{iso:<6} normals {n:<3} brickvol {sorted(ws)[len(ws) // 2]:7.3f} s "
      f"(first {j['runs'][0]:.3f} s)  {j['triangles']} triangles, {j['cache_evictions']} evictions",
      file=sys.stderr)
EOF
}

run_vtk() { # round dataset iso normals(on|off)
  local r=$1 d=$2 iso=$3 n=$4
  local out=()
  # The first round's normals-on run also writes VTK's mesh, outside the timing, to compare.
  [[ $r == 1 && $n == on ]] && out=(-o "$work/vtk-$d$iso.vtk")
  "$py" scripts/vtk_iso_peer.py "$(raw_of "$d")" --iso "$iso" --threads "$threads" \
    --backend STDThread --runs "$runs" --normals "$n" "${out[@]}" > "$work/vtk-$d$iso-$n.json"
  "$py" - "$work/vtk-$d$iso-$n.json" "$r" "$d" "$iso" "$n" "$(cut -d' ' -f1 /proc/loadavg)" \
    >> "$runs_csv" << 'EOF'
import json, sys
path, r, d, iso, n, load = sys.argv[1:]
j = json.load(open(path))
v = j["variants"][0]
for i, s in enumerate(v["seconds"], 1):
    print(f"{r},{d},{iso},{n},vtk,{i},{s},{v['triangles']},{v['points']},{v['area']},,{load}")
print(f"round {r}  {d}:{iso:<6} normals {n:<3} vtk      {v['seconds_median']:7.3f} s "
      f"(warm-up {v['warmup_seconds']:.3f} s)  {v['triangles']} triangles, "
      f"{j['backend']} × {j['threads']}", file=sys.stderr)
EOF
}

load_before=$(uptime)
echo "load before: $load_before"
for ((r = 1; r <= rounds; r++)); do
  for c in "${clist[@]}"; do
    d=${c%%:*}
    iso=${c#*:}
    for n in on off; do
      if ((r % 2)); then
        run_ours "$r" "$d" "$iso" "$n"
        run_vtk "$r" "$d" "$iso" "$n"
      else
        run_vtk "$r" "$d" "$iso" "$n"
        run_ours "$r" "$d" "$iso" "$n"
      fi
    done
  done
done
load_after=$(uptime)
echo "load after:  $load_after"

model=$(lscpu 2> /dev/null | sed -n 's/^Model name:[[:space:]]*//p' | head -1)
[[ -n $model ]] || model=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')
mem=$(awk '/^MemTotal:/ { printf "%.1f GiB", $2 / 1048576 }' /proc/meminfo)
commit=$(git rev-parse --short HEAD 2> /dev/null || echo unknown)
first=${clist[0]}
labels=()
for d in "${datasets[@]}"; do labels+=("$d=$(label_of "$d")"); done
"$py" - "$runs_csv" "$work/vtk-${first%%:*}${first#*:}-on.json" "$work/summary.csv" \
  "$model" "$(nproc)" "$mem" "$(date -u '+%Y-%m-%d %H:%M UTC')" "$load_before" "$load_after" \
  "$bin" "$commit" "$rounds" "$runs" "$threads" "${cache:+$cache MiB}${cache:-the default}" "${labels[@]}" << 'EOF' | tee "$work/results.md"
import csv, json, statistics, sys
(runs_csv, vtk_json, summary_csv, model, nproc, mem, date, before, after, bin_, commit, rounds,
 runs, threads, cache, *labels) = sys.argv[1:]
labels = dict(l.split("=", 1) for l in labels)
rows = list(csv.DictReader(open(runs_csv)))
vtk = json.load(open(vtk_json))
keys = []
for r in rows:
    k = (r["dataset"], r["iso"], r["normals"])
    if k not in keys:
        keys.append(k)
load = lambda s: s.split("load average:")[-1].strip()
print(f"\n**Isosurface vs VTK** — `brickvol iso` (warm store) against vtkFlyingEdges3D, "
      f"{rounds} rounds × {runs} timed warm runs each, {threads} threads each\n")
print(f"Machine: {model}, {nproc} cores, {mem}; {date}; load average {load(before)} before, "
      f"{load(after)} after. brickvol `{bin_}` (checkout {commit}), brick cache {cache}; "
      f"VTK {vtk['vtk_version']} ({vtk['backend']} backend, {vtk['threads']} threads).\n")
print("| dataset | iso | normals | triangles ours | triangles VTK | Δ triangles | vertices ours / VTK | "
      "ours s, median (min–max) | VTK s, median (min–max) | VTK / ours, medians (minima) | "
      "area ours vs VTK |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
out = csv.writer(open(summary_csv, "w", newline=""))
out.writerow(["dataset", "iso", "normals", "triangles_ours", "triangles_vtk", "vertices_ours",
              "vertices_vtk", "ours_median_s", "ours_min_s", "ours_max_s", "vtk_median_s",
              "vtk_min_s", "vtk_max_s", "vtk_over_ours", "vtk_over_ours_min", "area_ours", "area_vtk",
              "area_rel_diff", "ours_cache_evictions"])
verdict = []
for d, iso, n in keys:
    sel = [r for r in rows if (r["dataset"], r["iso"], r["normals"]) == (d, iso, n)]
    o = [r for r in sel if r["tool"] == "brickvol"]
    v = [r for r in sel if r["tool"] == "vtk"]
    os_, vs = [float(r["seconds"]) for r in o], [float(r["seconds"]) for r in v]
    om, vm = statistics.median(os_), statistics.median(vs)
    ot, vt = int(o[-1]["triangles"]), int(v[-1]["triangles"])
    ov, vv = int(o[-1]["vertices"]), int(v[-1]["vertices"])
    oa, va = float(o[-1]["area"]), float(v[-1]["area"])
    ev = max(int(r["cache_evictions"]) for r in o)
    ratio, da = vm / om, (oa - va) / va
    print(f"| {labels[d]} | {iso} | {n} | {ot:,} | {vt:,} | {(ot - vt) / vt:+.2%} | {ov:,} / {vv:,} | "
          f"{om:.3f} ({min(os_):.3f}–{max(os_):.3f}) | {vm:.3f} ({min(vs):.3f}–{max(vs):.3f}) | "
          f"{ratio:.2f}× ({min(vs) / min(os_):.2f}×) | {da:+.3%} |")
    out.writerow([d, iso, n, ot, vt, ov, vv, om, min(os_), max(os_), vm, min(vs), max(vs), ratio,
                  min(vs) / min(os_), oa, va, da, ev])
    verdict.append((d, iso, n, ratio, ev))
print("\nVTK / ours > 1 means brickvol is faster; the goal is judged on the medians, the ratio of the "
      "minima (each tool's best run) is the less disturbed by other work on a shared machine. "
      "Area: (ours − VTK) / VTK, ours from `--json` \"area\", VTK's from vtkMassProperties. Triangle counts differ where ambiguous cells are "
      "resolved differently (ours MC33, VTK flying edges).")
for d, iso, n, ratio, ev in verdict:
    note = f"; {ev} cache evictions in a run (warm runs decoded again)" if ev else ""
    print(f"- {labels[d]} at {iso}, normals {n}: goal (≥ 2× faster than VTK) "
          f"{'met' if ratio >= 2.0 else 'not met'}: {ratio:.2f}×{note}")
EOF
