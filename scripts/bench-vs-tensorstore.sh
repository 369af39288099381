#!/usr/bin/env bash
# Side-by-side build benchmark: brickvol against tensorstore's pyramid writer on the same input.
#
#   scripts/bench-vs-tensorstore.sh [-n RUNS] [-i RAW] [-b BIN]... [-- BRICKVOL BUILD ARGS]
#
# Runs every brickvol binary given with -b (default: target/release/brickvol) and the tensorstore
# peer (scripts/peer-tensorstore.py, from /work/peers-venv; see its header) alternately, RUNS times
# each (default 5), on the same raw input (default out/bench/ct-phantom-512x512x1871.raw, made by
# `brickvol gen ct-phantom -o out/bench/ct-phantom-512x512x1871.raw`). The input is read once
# before the first run so the page cache is warm for everyone. Prints the load (uptime) before and
# after, every run, and a table of medians (min–max): seconds, MB/s of input, and the ratio of each
# tool's MB/s to tensorstore's in the same run set. Only ratios from one invocation compare: the
# machine is shared.
set -euo pipefail
cd "$(dirname "$0")/.."

runs=5
raw=out/bench/ct-phantom-512x512x1871.raw
bins=()
py=/work/peers-venv/bin/python
while [[ $# -gt 0 ]]; do
  case "$1" in
    -n) runs=$2; shift 2 ;;
    -i) raw=$2; shift 2 ;;
    -b) bins+=("$2"); shift 2 ;;
    --) shift; break ;;
    *) echo "unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
  esac
done
extra=("$@")
[[ ${#bins[@]} -eq 0 ]] && bins=(target/release/brickvol)
[[ -f $raw ]] || { echo "$raw missing: brickvol gen ct-phantom -o $raw" >&2; exit 2; }
[[ -x $py ]] || { echo "$py missing: scripts/install-peers.sh" >&2; exit 2; }

work=out/bench/vs-ts
mkdir -p "$work"
results=$work/results.tsv
: > "$results"
cat "$raw" > /dev/null # warm the page cache
echo "load before: $(uptime)"
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores"

for ((r = 1; r <= runs; r++)); do
  for b in "${bins[@]}"; do
    json=$("$b" build "$raw" -o "$work/bv.bvol" --force --json "${extra[@]}")
    s=$(echo "$json" | "$py" -c 'import json,sys; d=json.load(sys.stdin); print(d["seconds"], d["input_bytes"], d["peak_rss_bytes"] or 0)')
    read -r secs bytes rss <<< "$s"
    printf '%s\t%s\t%s\t%s\t%s\n' "$r" "$b" "$secs" "$bytes" "$rss" >> "$results"
    printf 'run %d  %-40s %6.2f s  %5.0f MiB\n' "$r" "$b" "$secs" "$(echo "$rss / 1048576" | bc -l)"
    rm -rf "$work/bv.bvol"
  done
  json=$("$py" scripts/peer-tensorstore.py "$raw" -o "$work/ts" --json)
  s=$(echo "$json" | "$py" -c 'import json,sys; d=json.load(sys.stdin); print(d["seconds"], d["input_bytes"], d["peak_rss_bytes"])')
  read -r secs bytes rss <<< "$s"
  printf '%s\t%s\t%s\t%s\t%s\n' "$r" tensorstore "$secs" "$bytes" "$rss" >> "$results"
  printf 'run %d  %-40s %6.2f s  %5.0f MiB\n' "$r" tensorstore "$secs" "$(echo "$rss / 1048576" | bc -l)"
  rm -rf "$work/ts"
done
echo "load after:  $(uptime)"

"$py" - "$results" <<'EOF'
import statistics, sys
rows = [l.rstrip("\n").split("\t") for l in open(sys.argv[1])]
tools = []
for r in rows:
    if r[1] not in tools:
        tools.append(r[1])
secs = {t: [float(r[2]) for r in rows if r[1] == t] for t in tools}
size = int(rows[0][3])
ts_med = statistics.median(secs["tensorstore"])
print(f"\n{len(secs['tensorstore'])} runs each, medians (min–max), input {size / 1e6:.1f} MB\n")
print("| tool | seconds | MB/s | × tensorstore MB/s |")
print("|---|---|---|---|")
for t in tools:
    s = secs[t]
    m = statistics.median(s)
    print(f"| {t} | {m:.2f} ({min(s):.2f}–{max(s):.2f}) | {size / 1e6 / m:.0f} | {ts_med / m:.2f} |")
EOF
