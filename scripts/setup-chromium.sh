#!/usr/bin/env bash
# Headless Chromium for the browser test (tests/apps/test_play_browser.py): Debian's `chromium`
# package, installed with apt-get when it is missing (as root, no prompt). Playwright drives that
# executable; it never downloads a browser of its own. SAMPO_CHROMIUM=PATH names another browser.
set -uo pipefail
if [ -n "${SAMPO_CHROMIUM:-}" ] || command -v chromium >/dev/null 2>&1; then
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "[setup] chromium is missing and apt-get is unavailable: the browser test will fail" >&2
  exit 0
fi
if [ "$(id -u)" != "0" ]; then
  echo "[setup] chromium is missing; install it as root: apt-get install -y chromium" >&2
  exit 0
fi
echo "[setup] installing chromium (apt-get)"
export DEBIAN_FRONTEND=noninteractive
log="$(mktemp)"
if ! { apt-get update -qq && apt-get install -y -qq chromium; } </dev/null >"$log" 2>&1; then
  tail -n 20 "$log" >&2
  echo "[setup] could not install chromium: the browser test will fail" >&2
fi
rm -f "$log"
exit 0
