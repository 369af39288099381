#!/usr/bin/env bash
# Builds the cargo-fuzz targets in fuzz/ and runs each for a bounded time, then prints execs,
# execs/s and crashes per target.
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET ...]     # default: 60 s, every target
#
# Needs a nightly toolchain (`cargo +nightly`) and cargo-fuzz (`cargo install cargo-fuzz`).
# Each target starts from its committed seeds (fuzz/seeds/TARGET) plus what earlier runs found
# (fuzz/corpus/TARGET, git-ignored). A crash, timeout or out-of-memory input is saved under
# fuzz/artifacts/TARGET/ (git-ignored) and ends that target's run; the script goes on with the
# next target and exits 1 at the end if any target failed. Reproduce one with
#   cargo +nightly fuzz run -s none TARGET fuzz/artifacts/TARGET/crash-...
# and turn it into a regression unit test in crates/volume.
#
# Environment:
#   FUZZ_SANITIZER   address | none (default none: the fuzzed code paths are safe Rust; the only
#                    `unsafe` of the volume crate maps files, and the targets read from memory)
#   FUZZ_JOBS        parallel fuzzing processes per target (default 1; libFuzzer -fork=N)
#   FUZZ_MAX_LEN     longest input in bytes (default 4096)
#   FUZZ_ARGS        extra libFuzzer arguments
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SECS="${1:-60}"
shift || true
ALL=(nrrd nifti vtk raw_sidecar store_open mesh_read)
TARGETS=("$@")
[ ${#TARGETS[@]} -eq 0 ] && TARGETS=("${ALL[@]}")
SAN="${FUZZ_SANITIZER:-none}"
JOBS="${FUZZ_JOBS:-1}"
MAX_LEN="${FUZZ_MAX_LEN:-4096}"

case "$SECS" in
'' | *[!0-9]*)
    echo "usage: scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET ...]" >&2
    exit 2
    ;;
esac
if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
    echo "cargo-fuzz on a nightly toolchain is needed: rustup toolchain install nightly && cargo install cargo-fuzz" >&2
    exit 2
fi

cd "$ROOT/fuzz" || exit 2
echo "building ${TARGETS[*]} (sanitizer: $SAN)"
for t in "${TARGETS[@]}"; do
    cargo +nightly fuzz build -s "$SAN" "$t" || exit 2
done

mkdir -p logs
failed=0
rows=()
for t in "${TARGETS[@]}"; do
    mkdir -p "corpus/$t" "artifacts/$t"
    before=$(find "artifacts/$t" -type f | wc -l)
    log="logs/$t.log"
    touch "logs/$t.start"
    args=(-max_total_time="$SECS" -max_len="$MAX_LEN" -timeout=10 -rss_limit_mb=2048
        -print_final_stats=1 -artifact_prefix="artifacts/$t/")
    [ "$JOBS" -gt 1 ] && args+=(-fork="$JOBS")
    # shellcheck disable=SC2206
    [ -n "${FUZZ_ARGS:-}" ] && args+=(${FUZZ_ARGS})
    echo "fuzzing $t for ${SECS}s (log: fuzz/$log)"
    start=$(date +%s)
    cargo +nightly fuzz run -s "$SAN" "$t" "corpus/$t" "seeds/$t" -- "${args[@]}" >"$log" 2>&1
    rc=$?
    secs=$(($(date +%s) - start))
    after=$(find "artifacts/$t" -type f | wc -l)
    crashes=$((after - before))
    # Execs: libFuzzer's final stats, else (fork mode, or a crash before them) its last status line.
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
    if [ -z "$execs" ]; then
        execs=$(grep -oE '^#[0-9]+' "$log" | tail -1 | tr -d '#')
    fi
    execs=${execs:-0}
    rate=$((execs / (secs > 0 ? secs : 1)))
    corpus=$(find "corpus/$t" -type f | wc -l)
    if [ "$rc" -ne 0 ] || [ "$crashes" -gt 0 ]; then
        failed=1
        status="FAILED (exit $rc): $(find "artifacts/$t" -type f -newer "logs/$t.start" 2>/dev/null | head -3 | tr '\n' ' ')"
        grep -m1 -E "panicked at|ERROR: libFuzzer|deadly signal|out-of-memory|timeout" "$log" | sed 's/^/    /'
    else
        status="ok"
    fi
    rows+=("$(printf '%-12s %12s %9s %6ss %8s %8s  %s' "$t" "$execs" "$rate" "$secs" "$crashes" "$corpus" "$status")")
done

echo
printf '%-12s %12s %9s %7s %8s %8s  %s\n' target execs execs/s time crashes corpus status
for r in "${rows[@]}"; do echo "$r"; done
exit "$failed"
