#!/usr/bin/env bash
# Install the Debian packages the host test suite needs (idempotent): systemd, for
# `systemd-analyze verify` of deploy/*.service (tests/test_deploy.py); Node.js and npm, to run
# Foxglove's own JSON-schema parser on the logs' schemas (tests/test_foxglove.py); Chromium, to
# open `hil report`'s HTML page in a real headless browser (tests/test_report_html.py).
# Nothing happens when they are present; otherwise apt-get as root, or through sudo when not root.
set -euo pipefail

need=()
command -v systemd-analyze >/dev/null || need+=(systemd)
command -v node >/dev/null || need+=(nodejs)
command -v npm >/dev/null || need+=(npm)
command -v chromium >/dev/null || need+=(chromium)
if [ ${#need[@]} -eq 0 ]; then
    exit 0
fi
if ! command -v apt-get >/dev/null; then
    echo "install_host_packages.sh: no apt-get here; install ${need[*]} yourself" >&2
    exit 1
fi
if [ "$(id -u)" -eq 0 ]; then
    sudo=()
elif command -v sudo >/dev/null; then
    sudo=(sudo)
else
    echo "install_host_packages.sh: need root (or sudo) to install: ${need[*]}" >&2
    exit 1
fi
echo "install_host_packages.sh: installing ${need[*]}"
export DEBIAN_FRONTEND=noninteractive
"${sudo[@]}" apt-get update -qq
"${sudo[@]}" env DEBIAN_FRONTEND=noninteractive \
    apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
