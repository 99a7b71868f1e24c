#!/bin/sh
# Installs what tests/integration/test_compose.py needs on Debian bookworm, as root.
# Idempotent and quiet: installs only what is missing.
#   sh tests/integration/install_podman.sh            (podman-compose into ./.venv if it exists, else system pip)
#   VENV=/path/to/venv sh tests/integration/install_podman.sh
set -eu

if [ "$(id -u)" -ne 0 ]; then
    echo "install_podman.sh: run as root" >&2
    exit 1
fi

# podman 4.3 (netavark + aardvark-dns come with it: the compose network's bridge and service-name DNS),
# runc (crun fails here: cgroups hybrid mode), debootstrap for the local base image, and the usual helpers.
PACKAGES="podman runc debootstrap uidmap fuse-overlayfs slirp4netns netavark aardvark-dns iptables ca-certificates"
MISSING=""
for package in $PACKAGES; do
    dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" || MISSING="$MISSING $package"
done
if [ -n "$MISSING" ]; then
    export DEBIAN_FRONTEND=noninteractive
    timeout 300 apt-get update -qq
    # shellcheck disable=SC2086
    timeout 900 apt-get install -y -qq --no-install-recommends $MISSING >/dev/null
fi

# podman-compose (PyPI) into the project's venv, where the test looks first; else the system's pip.
REPO=$(cd "$(dirname "$0")/../.." && pwd)
VENV=${VENV:-$REPO/.venv}
if [ -x "$VENV/bin/pip" ]; then
    [ -x "$VENV/bin/podman-compose" ] || timeout 600 "$VENV/bin/pip" install -q "podman-compose>=1.6,<2"
elif ! command -v podman-compose >/dev/null 2>&1; then
    python3 -m pip --version >/dev/null 2>&1 || {
        timeout 300 apt-get update -qq
        DEBIAN_FRONTEND=noninteractive timeout 900 apt-get install -y -qq --no-install-recommends python3-pip >/dev/null
    }
    timeout 600 python3 -m pip install -q --break-system-packages "podman-compose>=1.6,<2"
fi
