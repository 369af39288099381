#!/usr/bin/env bash
# Installs Mesa's lavapipe (Vulkan on the CPU) where no Vulkan driver is present, so that the GPU
# tests run on Vulkan as well as on GL (Mesa's llvmpipe through EGL, which needs nothing beyond the
# machine image's libegl-mesa0). Idempotent and quiet: with a Vulkan ICD present it does nothing.
# Where it cannot install (no apt-get, no root and no password-less sudo, no network) it says so
# and carries on, since the GL backend still runs the tests; under CI=true it fails instead,
# because CI must test both backends.
set -euo pipefail
shopt -s nullglob

icds=(/usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json)
if ((${#icds[@]})); then
    exit 0
fi

fail() {
    echo "gpu-setup: $*" >&2
    if [[ "${CI:-}" == true ]]; then
        exit 1
    fi
    echo "gpu-setup: carrying on: the GPU tests run on the GL backend (llvmpipe) alone" >&2
    exit 0
}

if ! command -v apt-get >/dev/null 2>&1; then
    fail "no Vulkan driver, and no apt-get to install Mesa's lavapipe (package mesa-vulkan-drivers)"
fi
if [[ $(id -u) -eq 0 ]]; then
    as_root=()
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
    as_root=(sudo -n)
else
    fail "no Vulkan driver; install Mesa's lavapipe as root: apt-get install mesa-vulkan-drivers libvulkan1"
fi

export DEBIAN_FRONTEND=noninteractive
log=$(mktemp)
trap 'rm -f "$log"' EXIT
install() {
    "${as_root[@]}" apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1 >>"$log" 2>&1
}
# The package lists may be missing or stale on a fresh machine: update once and retry.
if ! install && ! { "${as_root[@]}" apt-get update -qq >>"$log" 2>&1 && install; }; then
    tail -n 20 "$log" >&2
    fail "installing mesa-vulkan-drivers failed (see above)"
fi
icds=(/usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json)
if ((${#icds[@]} == 0)); then
    fail "mesa-vulkan-drivers installed no Vulkan ICD under /usr/share/vulkan/icd.d"
fi
echo "gpu-setup: installed Mesa's lavapipe (Vulkan on the CPU)"
