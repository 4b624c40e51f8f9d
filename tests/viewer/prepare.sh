#!/usr/bin/env bash
# Ready a machine for the live view's browser test (tests/viewer/test_browser.py): Debian's
# Chromium at /usr/bin/chromium, which Playwright drives (no browser download: `playwright
# install` cannot reach its servers here). Idempotent: does nothing when it is there.
set -euo pipefail

say() { printf 'prepare-browser: %s\n' "$*"; }
if [ -x /usr/bin/chromium ]; then
    say "chromium present: $(/usr/bin/chromium --version 2>/dev/null | head -n 1)"
    exit 0
fi
if [ "$(id -u)" -eq 0 ]; then SUDO=(); elif command -v sudo >/dev/null; then SUDO=(sudo); else
    say "FAILED: needs root to apt-get install chromium"; exit 1
fi
say "apt-get update"
"${SUDO[@]}" apt-get update -qq || { say "FAILED: apt-get update"; exit 1; }
say "apt-get install chromium"
"${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null \
    || { say "FAILED: apt-get install chromium"; exit 1; }
[ -x /usr/bin/chromium ] || { say "FAILED: no /usr/bin/chromium after installing it"; exit 1; }
say "installed $(/usr/bin/chromium --version 2>/dev/null | head -n 1)"
