#!/usr/bin/env bash
# Make sure Debian's chromium is installed (the service page is tested in it, headless,
# driven by Playwright: no browser download). Installs the package when missing and we are root.
set -euo pipefail
if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then
  exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing chromium from Debian's packages..." >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >&2
  apt-get install -y -qq chromium >&2
else
  echo "chromium not found; install Debian's 'chromium' package" >&2
  exit 1
fi
