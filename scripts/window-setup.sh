#!/usr/bin/env bash
# Installs what the viewer's window test needs where it is missing: Xvfb (a virtual X server)
# and the X libraries winit opens at run time (libxkbcommon-x11, libXcursor, libXrandr, libXi).
# Idempotent and quiet. Where it cannot install (no apt-get, no root and no password-less sudo,
# no network) it says so and carries on, and the window test skips; under CI=true it fails
# instead, because CI must test the window.
set -euo pipefail

have() {
    command -v Xvfb >/dev/null 2>&1 || return 1
    local lib
    for lib in libxkbcommon-x11.so.0 libXcursor.so.1 libXrandr.so.2 libXi.so.6; do
        ldconfig -p 2>/dev/null | grep -q "$lib" || return 1
    done
}
if have; then
    exit 0
fi

fail() {
    echo "window-setup: $*" >&2
    if [[ "${CI:-}" == true ]]; then
        exit 1
    fi
    echo "window-setup: carrying on: the viewer's window test skips (the offscreen ones run)" >&2
    exit 0
}

if ! command -v apt-get >/dev/null 2>&1; then
    fail "no Xvfb, and no apt-get to install it (packages xvfb libxkbcommon-x11-0 libxcursor1 libxrandr2 libxi6)"
fi
if [[ $(id -u) -eq 0 ]]; then
    as_root=()
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
    as_root=(sudo -n)
else
    fail "no Xvfb; install it as root: apt-get install xvfb libxkbcommon-x11-0 libxcursor1 libxrandr2 libxi6"
fi

export DEBIAN_FRONTEND=noninteractive
log=$(mktemp)
trap 'rm -f "$log"' EXIT
install() {
    "${as_root[@]}" apt-get install -y -qq --no-install-recommends \
        xvfb xauth libxkbcommon-x11-0 libxcursor1 libxrandr2 libxi6 >>"$log" 2>&1
}
if ! install && ! { "${as_root[@]}" apt-get update -qq >>"$log" 2>&1 && install; }; then
    tail -n 20 "$log" >&2
    fail "installing xvfb failed (see above)"
fi
have || fail "xvfb and the X libraries installed, yet Xvfb or a library is still missing"
echo "window-setup: installed Xvfb and the X libraries the viewer's window needs"
